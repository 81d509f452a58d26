"""Errors a user can cause, each naming the bad value and what is accepted."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence


class UsageError(ValueError):
    """A bad name, flag or value given by the user. The front doors print it and exit with code 2."""


class ConfigError(UsageError):
    """A malformed config: an unknown key, a wrong type, an unreadable file. The message names the key."""


class OptionError(ConfigError):
    """A value an option of a component cannot take (a strategy's ``lam``, a cache's ``tokens``); ``option`` names
    the option, so that whoever built the component from a config names the whole key
    (``strategy_options.ewc.lam``, ``eval.cache_tokens``)."""

    def __init__(self, option: str, message: str) -> None:
        super().__init__(message)
        self.option = option


def int_option(owner: str, option: str, value: object, *, low: int) -> int:
    """``value`` as an integer >= ``low``, else :class:`OptionError` naming ``owner``'s option, the value and the bound.

    Examples:
        >>> int_option("packnet", "retrain_epochs", 15, low=0)
        15
        >>> int_option("ewc", "chunk_size", "x", low=1)
        Traceback (most recent call last):
        ...
        configs.errors.OptionError: ewc: chunk_size must be an integer >= 1, got 'x'
    """
    error = OptionError(option, f"{owner}: {option} must be an integer >= {low}, got {value!r}")
    if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
        raise error
    try:
        number = int(value)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        raise error from None
    if number < low:
        raise error
    return number


def float_option(owner: str, option: str, value: object) -> float:
    """``value`` as a number, else :class:`OptionError` naming ``owner``'s option and the value."""
    try:
        if isinstance(value, bool):
            raise TypeError
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise OptionError(option, f"{owner}: {option} must be a number, got {value!r}") from None


class NonFiniteLossError(RuntimeError):
    """The training loss became NaN or infinite (raised by ``callbacks.guards.NaNGuard``). The front doors exit 1."""


def check_choice(value: str, accepted: Iterable[str], *, what: str) -> str:
    """Return ``value`` if it is one of ``accepted``, else raise :class:`UsageError` listing the accepted names.

    Args:
        value: the name the user gave.
        accepted: the names that are valid here.
        what: what kind of name it is ("strategy", "benchmark", ...), used in the message.

    Returns:
        ``value`` unchanged.

    Examples:
        >>> check_choice("cw10", ["cw10", "cw20"], what="benchmark")
        'cw10'
    """
    accepted = list(accepted)
    if value not in accepted:
        raise UsageError(f"unknown {what} {value!r}; accepted: {', '.join(accepted)}")
    return value


def comma_items(text: str, *, flag: str, example: str) -> list[str]:
    """The items of a comma list given to ``flag``, stripped; refused when one is empty (``1,,2``, ``tdgr,``).

    Raises:
        UsageError: naming the flag, its value and an example of what it takes.

    Examples:
        >>> comma_items("hammer, push-wall", flag="--tasks", example="hammer,push-wall")
        ['hammer', 'push-wall']
    """
    items = [item.strip() for item in str(text).split(",")]
    if not all(items):
        raise UsageError(f"{flag} {text!r} has an empty item; give a comma list such as {example}")
    return items


def int_at_least(low: int):
    """An argparse ``type``: an integer >= ``low``, else an error naming the value and the bound."""
    import argparse

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


SEED_MAX = 2**32 - 1  # numpy's seed range, which every seed of a run reaches through Lightning's seed_everything


def check_seeds(config: object, keys: Sequence[str] = ("seed", "data.seed")) -> None:
    """Refuse a seed of ``config`` (dotted attribute names) outside [0, 2^32 - 1], naming the key."""
    for key in keys:
        value: object = config
        for part in key.split("."):
            value = getattr(value, part)
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= SEED_MAX:
            raise ConfigError(f"config key {key!r} must be an integer in [0, {SEED_MAX}], got {value!r}")


def check_resume_overrides(overrides: Sequence[str], accepted: Iterable[str]) -> None:
    """Refuse ``--set key=value`` items of a resumed run whose key is not in ``accepted`` (hardware keys only).

    Raises:
        UsageError: naming the key and the accepted ones.

    Examples:
        >>> check_resume_overrides(["trainer.threads=1"], ["trainer.threads"])
    """
    accepted = sorted(accepted)
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        if key not in accepted:
            raise UsageError(f"--resume continues the run with its saved config; --set {key} would change what it "
                             f"computes (a resumed run accepts only {', '.join(accepted)})")


def check_owned_overrides(overrides: Sequence[str], owned: Mapping[str, str]) -> None:
    """Refuse ``--set key=value`` items that reach a key another flag owns (the key itself, a key under it or a
    section holding it).

    Args:
        overrides: the ``--set`` items.
        owned: dotted key -> what to do instead (``"the run's task is --task"``).

    Raises:
        UsageError: naming the item's key and what to do instead.

    Examples:
        >>> check_owned_overrides(["train.lr=1e-3"], {"task": "the run's task is --task"})
    """
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        for owner, instead in owned.items():
            if key == owner or key.startswith(owner + ".") or owner.startswith(key + "."):
                raise UsageError(f"--set {key}: {instead}")
