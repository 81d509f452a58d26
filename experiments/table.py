"""A table of results as data: the runs it needs (a product of axes), its metrics and the thesis' numbers.

A table file (``configs/experiments/<name>.yaml``) names one chapter's front door, the axes whose product gives its
runs, the metric columns, the reference row every other row is tested against, and the thesis' published value of
every cell. Every run of a table is exactly a command a user could type (:meth:`RunSpec.command`), in a run folder
whose name says what it computed (:attr:`RunSpec.run_id`), so two tables that need the same run share it.

Example::

    table = load_table("cw10")
    specs = table.runs("small", seeds=[1, 2], only={"strategy": ["finetune", "tdgr"]})
    specs[0].command("runs/experiments/lifelong/finetune-cw10-small-1", threads=1)
"""

from __future__ import annotations

import argparse
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from configs import CONFIG_ROOT, UsageError
from configs.compose import yaml_problem
from experiments.claims import Claim, parse_claims

TABLE_ROOT = CONFIG_ROOT / "experiments"
PRESETS = ("smoke", "small", "paper")
CHAPTERS = {"lifelong": "lifelong.fit", "memory": "memory.fit"}
# What a table may run on each finished run (``after:``), by chapter: module -> the file it writes in the run folder.
AFTER_MODULES = {"memory": {"memory.evaluate": "cache_budget.json"}}
# The config key a run's CPU threads are set by, the same in both chapters: a hardware key, allowed on --resume.
THREADS_KEY = "trainer.threads"
GENERATIVE = ("tdgr", "dgr", "cril")


# The thesis' number a metric is compared with: it evaluated the final weights, so "success_final" is its "success".
THESIS_METRIC = {"success_final": "success"}

@dataclass(frozen=True)
class Axis:
    """One axis of a table: how its value reaches the command line, and when it does not matter.

    Args:
        name: the axis name (``strategy``, ``replay_ratio``, ...), used by ``--only`` and in ``variant``.
        flag: the front door's flag for it (``--replay-ratio``), or ``None``.
        set: a ``--set`` key for it (``{strategy}`` is replaced by the run's strategy), or ``None``.
        default: the value the front door uses when the flag is not given; a run at the default leaves the
            flag out and its run folder name does not mention the axis.
        applies_to: the values of the method axis this axis means something for (``None``: all); for the
            others the axis collapses to its default.
        identity: a built-in axis that always names the run (strategy, benchmark, task, method).
        labels: the values' names, each for what reaches the command line (``{first: [0], last: [-1]}``): the run
            folder, ``--only`` and the report use the name.
    """

    name: str
    flag: str | None = None
    set: str | None = None
    default: Any = None
    applies_to: tuple[str, ...] | None = None
    identity: bool = False
    labels: Mapping[str, Any] | None = None

    def arguments(self, value: Any, method: str) -> list[str]:
        if not self.identity and _same(value, self.default):
            return []
        given = self.labels[value] if self.labels else value
        if self.flag:
            return [self.flag, _text(given)]
        if self.set:
            return ["--set", f"{self.set.format(strategy=method)}={_yaml_value(given)}"]
        raise UsageError(f"axis {self.name!r} has neither a flag nor a set key")


# The axes each front door knows; a table file may add its own (``{set: KEY, default: V}``) or override these.
BUILTIN_AXES: dict[str, dict[str, Axis]] = {
    "lifelong": {
        "strategy": Axis("strategy", flag="--strategy", identity=True),
        "generator": Axis("generator", flag="--generator", default="diffusion", applies_to=GENERATIVE),
        "benchmark": Axis("benchmark", flag="--benchmark", identity=True),
        "tasks": Axis("tasks", flag="--tasks", identity=True),  # a custom stream: "hammer,push-wall"
        "replay_ratio": Axis("replay_ratio", flag="--replay-ratio", default=0.9, applies_to=GENERATIVE),
        "replay_length": Axis("replay_length", set="strategy_options.{strategy}.replay_length", default="global",
                              applies_to=GENERATIVE),
        "ewc_lambda": Axis("ewc_lambda", flag="--ewc-lambda", default=100.0, applies_to=("ewc",)),
    },
    "memory": {
        "task": Axis("task", flag="--task", identity=True),
        "method": Axis("method", flag="--method", identity=True),
        "annotated_fraction": Axis("annotated_fraction", flag="--annotated-fraction", default=1.0,
                                   applies_to=("attention-tuner",)),
        "annotation_noise": Axis("annotation_noise", flag="--annotation-noise", default=0.0,
                                 applies_to=("attention-tuner",)),
        "noise_q": Axis("noise_q", set="data.noise_q", default=False, applies_to=("attention-tuner",)),
        "layers": Axis("layers", set="tuner.layers", default=[0], applies_to=("attention-tuner",)),
        "heads": Axis("heads", set="tuner.heads", default="one", applies_to=("attention-tuner",)),
    },
}
METHOD_AXIS = {"lifelong": "strategy", "memory": "method"}
# The order of a run folder's name: lifelong ``tdgr-gan-cw10-small-1``, memory ``hallway-small-vanilla-1``
# (the names the committed records already have).
NAME_ORDER = {"lifelong": ("strategy", "generator", "benchmark", "tasks", "@preset"),
              "memory": ("task", "@preset", "method")}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return float(a) == float(b)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return "+".join(_text(v) for v in value)
    return str(value)


def _canonical(text: str) -> str:
    """A value typed after ``--only`` as the table writes it (``0.50`` -> ``0.5``, ``[1]`` -> ``1``)."""
    try:
        return _text(yaml.safe_load(str(text)))
    except yaml.YAMLError:
        return str(text)


def _yaml_value(value: Any) -> str:
    if isinstance(value, (list, tuple, bool)):
        return yaml.safe_dump(value, default_flow_style=True).strip()
    return _text(value)


@dataclass(frozen=True)
class RunSpec:
    """One run of a table: a front-door command in a run folder named by what it computes.

    Attributes:
        chapter: ``lifelong`` or ``memory``.
        preset: ``smoke``, ``small`` or ``paper``.
        seed: the run seed.
        axes: every axis' value for this run (collapsed axes at their default).
        variant: the axes that differ from their defaults (what the table varies beyond method and stream).
        arguments: the front-door flags, without the run folder and hardware settings.
        run_id: the run folder's name, e.g. ``tdgr-cw10-small-replay_length=per_task-1``.
    """

    chapter: str
    preset: str
    seed: int
    axes: Mapping[str, Any]
    variant: Mapping[str, Any]
    arguments: tuple[str, ...]
    run_id: str
    extra_set: tuple[str, ...] = ()
    after: tuple[str, ...] = ()  # (module, *arguments) run on the finished run folder, or ()

    @property
    def after_writes(self) -> str | None:
        """The file the ``after`` step writes in the run folder (its result), or None without one."""
        return AFTER_MODULES[self.chapter][self.after[0]] if self.after else None

    def after_command(self, run_dir: str | Path, *, threads: int, python: str = "python") -> list[str]:
        """The command line of the ``after`` step on the finished run in ``run_dir`` (its rollouts on ``threads``
        cores: worker processes when more than one, else in the process)."""
        module, *args = self.after
        return [python, "-m", module, str(run_dir), *args, "--workers", str(threads if threads > 1 else 0)]

    @property
    def method(self) -> str:
        return str(self.axes[METHOD_AXIS[self.chapter]])

    @property
    def module(self) -> str:
        return CHAPTERS[self.chapter]

    def group(self) -> tuple[tuple[str, str], ...]:
        """What identifies this run's row: every axis but the seed."""
        return tuple(sorted((k, _text(v)) for k, v in self.axes.items()))

    def command(self, run_dir: str | Path, *, threads: int, resume: bool = False, python: str = "python",
                accelerator: str | None = None, from_previous: bool = False) -> list[str]:
        """The command line that runs (or, with ``resume``, continues) this run in ``run_dir``; ``from_previous``
        resumes from the previous resume point when the last one is damaged."""
        hardware = ["--set", f"{THREADS_KEY}={threads}"]
        if accelerator:
            hardware = ["--accelerator", accelerator, *hardware]
        if resume:
            return [python, "-m", self.module, "--resume", str(run_dir), *(["--from-previous"] if from_previous
                                                                           else []), *hardware]
        return [python, "-m", self.module, *self.arguments, "--run-dir", str(run_dir), *hardware]


@dataclass
class Table:
    """A table file, loaded and checked.

    Attributes:
        name: the table's name (its file stem).
        chapter: the front door its runs use.
        title: a one-line title (where in the thesis it is).
        axes: axis name -> the values the table takes.
        metrics: the metric columns, in order.
        reference: the axis values of the row every other row is tested against (Welch's t-test).
        seeds: preset -> the default seeds.
        thesis: the thesis' cells: each a mapping of axis values plus ``metric: [mean, ci90]`` in percent.
        set: ``--set`` overrides given to every run of the table.
        after: ``(module, *arguments)`` run on each finished run's folder (its result file in the run folder
            holds the table's metrics; the runs themselves are shared with the tables that train them).
        notes: a one-paragraph description printed with the report.
        claims: the thesis' claims about the table, checked by the report (:mod:`experiments.claims`).
        beyond_thesis: the table measures something the thesis did not (its claims are this project's).
    """

    name: str
    chapter: str
    title: str
    axes: dict[str, list[Any]]
    axis_specs: dict[str, Axis]
    metrics: list[str]
    reference: dict[str, Any]
    seeds: dict[str, list[int]]
    thesis: list[dict[str, Any]] = field(default_factory=list)
    set: list[str] = field(default_factory=list)
    after: tuple[str, ...] = ()
    notes: str = ""
    claims: list[Claim] = field(default_factory=list)
    beyond_thesis: bool = False
    source: Path | None = None

    @property
    def method_axis(self) -> str:
        return METHOD_AXIS[self.chapter]

    def runs(self, preset: str, *, seeds: Sequence[int] | None = None,
             only: Mapping[str, Sequence[str]] | None = None) -> list[RunSpec]:
        """Every run of the table at ``preset`` (deduplicated), optionally restricted by ``only``.

        Args:
            preset: the size preset.
            seeds: the seeds (default: the table's seeds for ``preset``).
            only: axis -> the values to keep (as text, as typed after ``--only``).

        Raises:
            UsageError: an unknown preset, an axis or value the table does not have.
        """
        if preset not in PRESETS:
            raise UsageError(f"unknown preset {preset!r} (accepted: {', '.join(PRESETS)})")
        seeds = list(seeds) if seeds is not None else list(self.seeds.get(preset, self.seeds.get("small", [1])))
        if not seeds:
            raise UsageError("no seeds to run")
        only = {k: [_canonical(v) for v in vs] for k, vs in (only or {}).items()}
        for key, values in only.items():
            if key == "seed":
                continue
            if key not in self.axes:
                raise UsageError(f"--only {key}=...: table {self.name!r} has no axis {key!r} "
                                 f"(its axes: {', '.join([*self.axes, 'seed'])})")
            known = {_text(v) for v in self.axes[key]}
            bad = [v for v in values if v not in known]
            if bad:
                raise UsageError(f"--only {key}={','.join(bad)}: not a value of table {self.name!r} "
                                 f"(accepted: {', '.join(sorted(known))})")
        if "seed" in only:
            bad = [v for v in only["seed"] if v not in {str(s) for s in seeds}]
            if bad:
                raise UsageError(f"--only seed={','.join(bad)}: not a seed of table {self.name!r} at {preset} "
                                 f"(its seeds: {', '.join(map(str, seeds))}; --seeds runs others)")
            seeds = [s for s in seeds if str(s) in only["seed"]]
        names = list(self.axes)
        out: dict[str, RunSpec] = {}
        for combo in itertools.product(*(self.axes[n] for n in names)):
            values = dict(zip(names, combo))
            method = str(values[self.method_axis])
            for n in names:  # an axis that does not apply to this method collapses to its default
                spec = self.axis_specs[n]
                if spec.applies_to is not None and method not in spec.applies_to:
                    values[n] = spec.default
            if any(_text(values[k]) not in vs for k, vs in only.items() if k != "seed"):
                continue
            for seed in seeds:
                run = self._spec(values, preset, int(seed))
                out.setdefault(run.run_id, run)
        if not out:
            chosen = " ".join(f"--only {k}={','.join(v)}" for k, v in only.items())
            raise UsageError(f"{chosen}: selects no run of table {self.name!r} (an axis that does not apply to a "
                             "method keeps its default there)")
        return list(out.values())

    def _spec(self, values: dict[str, Any], preset: str, seed: int) -> RunSpec:
        method = str(values[self.method_axis])
        args: list[str] = []
        variant: dict[str, Any] = {}
        for n, v in values.items():
            spec = self.axis_specs[n]
            args += spec.arguments(v, method)
            if not spec.identity and not _same(v, spec.default):
                variant[n] = v
        args += ["--preset", preset, "--seed", str(seed)]
        for s in self.set:
            args += ["--set", s.format(strategy=method)]
        parts: list[str] = []
        for key in NAME_ORDER[self.chapter]:
            if key == "@preset":
                parts.append(preset)
            elif key in values and (self.axis_specs[key].identity
                                    or not _same(values[key], self.axis_specs[key].default)):
                parts.append(_text(values[key]).replace(",", "+"))
        parts += [f"{k}={_text(v)}" for k, v in variant.items() if k not in NAME_ORDER[self.chapter]]
        parts += [s.format(strategy=method).replace("/", "_") for s in self.set]
        parts.append(str(seed))
        return RunSpec(chapter=self.chapter, preset=preset, seed=seed, axes=dict(values), variant=variant,
                       arguments=tuple(args), run_id="-".join(parts), extra_set=tuple(self.set), after=self.after)

    def thesis_value(self, axes: Mapping[str, Any], metric: str) -> list[float] | None:
        """The thesis' ``[mean, ci90]`` (percent) for the row with these axis values, or ``None``.

        The most specific entry whose every axis value matches wins (an entry without an axis matches any value).
        """
        best, best_n = None, -1
        metric = THESIS_METRIC.get(metric, metric)
        for entry in self.thesis:
            keys = [k for k in entry if k in self.axis_specs]
            if all(_text(entry[k]) == _text(axes.get(k, self.axis_specs[k].default)) for k in keys):
                if metric in entry and len(keys) > best_n:
                    best, best_n = entry[metric], len(keys)
        if best is None:
            return None
        if isinstance(best, (int, float)):
            return [float(best), float("nan")]
        return [float(best[0]), float(best[1]) if len(best) > 1 else float("nan")]

    def reference_axes(self, axes: Mapping[str, Any]) -> dict[str, Any]:
        """The axis values of the reference row for a row with ``axes`` (the same row but for the reference's
        axes; axes that do not apply to the reference method collapse to their default)."""
        out = {**axes, **self.reference}
        method = str(out[self.method_axis])
        for n, spec in self.axis_specs.items():
            if n in out and spec.applies_to is not None and method not in spec.applies_to:
                out[n] = spec.default
        return out


def table_names(root: Path = TABLE_ROOT) -> list[str]:
    return sorted(p.stem for p in root.glob("*.yaml"))


def accepted_names(chapter: str) -> dict[str, list[str]]:
    """What the front door of ``chapter`` accepts on each of its naming axes (packages' strategies and tasks too)."""
    if chapter == "lifelong":
        from envs.metaworld import BENCHMARK_NAMES
        from lifelong.registry import strategy_registry

        return {"strategy": list(strategy_registry()), "benchmark": [b for b in BENCHMARK_NAMES if b != "custom"]}
    from memory.config import accepted_methods, accepted_tasks

    return {"task": accepted_tasks(), "method": accepted_methods()}


def check_names(path: Path, chapter: str, axes: Mapping[str, list[Any]]) -> None:
    """Refuse a table whose runs would name an unknown strategy, benchmark, Meta-World task, memory task or method
    (each run would fail its attempts one by one, after the cluster started).

    Raises:
        UsageError: naming the file, the axis, the value and what is accepted.
    """
    accepted = accepted_names(chapter)
    for axis, values in axes.items():
        for value in values:
            if axis == "tasks":
                from envs.metaworld import UnknownNameError, canonical_task

                for task in str(value).split(","):
                    try:
                        canonical_task(task.strip())
                    except UnknownNameError as err:
                        raise UsageError(f"{path}: axis 'tasks': {err}") from None
                continue
            if axis not in accepted:
                continue
            for name in str(value).split(",") if axis == "strategy" else [str(value)]:
                if name.strip() not in accepted[axis]:
                    raise UsageError(f"{path}: axis {axis!r}: unknown {axis} {name.strip()!r}; accepted: "
                                     f"{', '.join(accepted[axis])}")


def load_table(name_or_path: str | Path, root: Path = TABLE_ROOT) -> Table:
    """Load a table by name (``cw10``) or from a YAML file.

    Raises:
        UsageError: no such table, or a malformed file (the message names the key).
    """
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = root / f"{name_or_path}.yaml"
    if not path.is_file():
        raise UsageError(f"unknown table {str(name_or_path)!r} (accepted: {', '.join(table_names(root))}, "
                         "or a path to a table file)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise UsageError(f"{path}: not valid YAML ({yaml_problem(err)})") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path}: a table file holds a mapping")
    known = {"table", "chapter", "title", "axes", "metrics", "reference", "seeds", "thesis", "set", "after", "notes",
             "claims", "beyond_thesis"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise UsageError(f"{path}: unknown key {unknown[0]!r} (accepted: {', '.join(sorted(known))})")
    chapter = data.get("chapter")
    if chapter not in CHAPTERS:
        raise UsageError(f"{path}: chapter {chapter!r} (accepted: {', '.join(CHAPTERS)})")
    specs = dict(BUILTIN_AXES[chapter])
    axes: dict[str, list[Any]] = {}
    for name, raw in (data.get("axes") or {}).items():
        if isinstance(raw, Mapping):
            unknown = sorted(set(raw) - {"values", *AXIS_KEYS})
            if unknown:
                raise UsageError(f"{path}: axis {name!r}: unknown key {unknown[0]!r} (accepted: values, "
                                 f"{', '.join(AXIS_KEYS)})")
            base = specs.get(name, Axis(name))
            extra = {k: raw[k] for k in AXIS_KEYS if k in raw}
            if "applies_to" in extra and extra["applies_to"] is not None:
                extra["applies_to"] = tuple(extra["applies_to"])
            specs[name] = Axis(**{**base.__dict__, **extra})
            values = raw.get("values")
            labels = extra.get("labels")
            if labels is not None:
                if not isinstance(labels, Mapping) or not labels:
                    raise UsageError(f"{path}: axis {name!r}: labels must map each value's name to what it sets")
                values = list(labels) if values is None else values
                for v in [*(values if isinstance(values, list) else []), specs[name].default]:
                    if str(v) not in labels:
                        raise UsageError(f"{path}: axis {name!r}: value {v!r} has no label (labels: "
                                         f"{', '.join(map(str, labels))})")
        else:
            values = raw
        if name not in specs:
            raise UsageError(f"{path}: axis {name!r} is not built in for {chapter} (built in: "
                             f"{', '.join(BUILTIN_AXES[chapter])}); give it as {{values: [...], set: KEY, "
                             "default: V}}")
        if not isinstance(values, list) or not values:
            raise UsageError(f"{path}: axis {name!r} needs a non-empty list of values")
        axes[name] = values
    check_names(path, chapter, axes)
    method_axis = METHOD_AXIS[chapter]
    streams = ["benchmark", "tasks"] if chapter == "lifelong" else ["task"]
    if method_axis not in axes or not any(s in axes for s in streams):
        raise UsageError(f"{path}: a {chapter} table needs the axes {method_axis!r} and "
                         f"{' or '.join(repr(s) for s in streams)}")
    reference = dict(data.get("reference") or {})
    for k in reference:
        if k not in axes:
            raise UsageError(f"{path}: reference names {k!r}, not an axis of the table")
    metrics = list(data.get("metrics") or [])
    if not metrics:
        raise UsageError(f"{path}: metrics: name at least one metric column")
    for name in metrics:
        check_metric(chapter, str(name), where=f"{path}: metrics")
    seeds = _seeds_of(data.get("seeds") or {"small": [1, 2, 3]}, path)
    _check_cells(path, axes, specs, reference, metrics, data.get("thesis") or [])
    after: tuple[str, ...] = ()
    if data.get("after") is not None:
        raw = data["after"]
        accepted = AFTER_MODULES.get(chapter, {})
        if not isinstance(raw, Mapping) or raw.get("module") not in accepted:
            got = raw.get("module") if isinstance(raw, Mapping) else raw
            raise UsageError(f"{path}: after: module {got!r} (accepted for {chapter}: "
                             f"{', '.join(accepted) or 'none'}), as {{module: M, args: [...]}}")
        after = (str(raw["module"]), *(str(a) for a in raw.get("args") or []))
    return Table(name=str(data.get("table") or path.stem), chapter=chapter, title=str(data.get("title", "")),
                 axes=axes, axis_specs={n: specs[n] for n in axes}, metrics=metrics, reference=reference,
                 seeds=seeds, thesis=list(data.get("thesis") or []), set=[str(s) for s in data.get("set") or []],
                 after=after, notes=str(data.get("notes", "")).strip(), source=path,
                 claims=_checked_claims(data.get("claims"), path, chapter, metrics, axes),
                 beyond_thesis=_flag(data.get("beyond_thesis", False), key="beyond_thesis", path=path))


# The metric columns a table may name: the run's own metrics.json numbers, and the derived ones (experiments.report).
# Each chapter's metrics a table can name -> their column headings in a report.
METRICS = {"lifelong": {"average_success": "success", "forward_transfer": "FT", "forgetting": "forgetting"},
           "memory": {"success": "success", "success_final": "success (final weights)",
                      "success_selected": "success (selected weights)"}}
DERIVED_METRICS = {"lifelong": "learned:K/P (the K-th of P passes)",
                   "memory": "cache:full, cache:K/POLICY[/wN][/SCORE][/all] (memory.evaluate's rows)"}


AXIS_KEYS = ("flag", "set", "default", "applies_to", "labels")


def _checked_claims(raw: Any, path: Path, chapter: str, metrics: Sequence[str],
                    axes: Mapping[str, list[Any]]) -> list[Claim]:
    """The table's claims (:func:`experiments.claims.parse_claims`), each side of this table naming a metric and
    axis values it has (a side of another table is checked when that table reports)."""
    claims = parse_claims(raw, where=str(path), metrics=metrics, axes=axes)
    for claim in claims:
        for side in claim.sides:
            if side.value is not None or side.table is not None:
                continue
            check_metric(chapter, side.metric, where=f"{path}: claim {claim.text!r}")
            for k, v in side.axes.items():
                _check_value(f"{path}: claim {claim.text!r}", axes, k, v)
    return claims


def _check_value(where: str, axes: Mapping[str, list[Any]], axis: str, value: Any) -> None:
    """Refuse a value the axis does not take, naming it and the values it takes."""
    if _text(value) not in {_text(x) for x in axes[axis]}:
        raise UsageError(f"{where}: {axis}={_text(value)} is not a value of the axis "
                         f"(values: {', '.join(_text(x) for x in axes[axis])})")


def _seeds_of(raw: Any, path: Path) -> dict[str, list[int]]:
    """A table's ``seeds:``: preset -> a list of integer seeds, checked."""
    if not isinstance(raw, Mapping):
        raise UsageError(f"{path}: seeds: map each preset to its seeds, e.g. {{small: [1, 2, 3]}}, got {raw!r}")
    out = {}
    for preset, values in raw.items():
        if preset not in PRESETS:
            raise UsageError(f"{path}: seeds: unknown preset {preset!r} (accepted: {', '.join(PRESETS)})")
        if not isinstance(values, list) or not values or not all(
                isinstance(v, int) and not isinstance(v, bool) for v in values):
            raise UsageError(f"{path}: seeds: {preset} needs a list of integer seeds, got {values!r}")
        out[str(preset)] = [int(v) for v in values]
    return out


def _check_cells(path: Path, axes: Mapping[str, list[Any]], specs: Mapping[str, Axis], reference: Mapping[str, Any],
                 metrics: Sequence[str], thesis: Any) -> None:
    """The reference row names values the table has; each thesis row names axes and metrics, with numbers."""
    for k, v in reference.items():
        _check_value(f"{path}: reference", axes, k, v)
    named = {*metrics, *(THESIS_METRIC.get(m, m) for m in metrics)}
    if not isinstance(thesis, list):
        raise UsageError(f"{path}: thesis: a list of rows, each axis values and metric: [mean, ci90]")
    for i, row in enumerate(thesis, 1):
        if not isinstance(row, Mapping):
            raise UsageError(f"{path}: thesis row {i}: a mapping of axis values and metric: [mean, ci90]")
        for key, value in row.items():
            if key in specs:
                continue
            if key not in named:
                raise UsageError(f"{path}: thesis row {i}: {key!r} is neither an axis nor a metric of the table "
                                 f"(metrics: {', '.join(sorted(named))})")
            numbers = value if isinstance(value, list) else [value]
            if not 1 <= len(numbers) <= 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                     for x in numbers):
                raise UsageError(f"{path}: thesis row {i}: {key} must be a number or [mean, ci90], got {value!r}")


CACHE_SCORES = ("max", "sum", "relative", "key")  # memory.cache.SCORES, without importing torch


def cache_metric_parts(name: str) -> tuple[str, str, int | None, str, str]:
    """``cache:K/POLICY[/wN][/SCORE][/all]`` -> ``(K, POLICY, N, SCORE, HEADS)``.

    N is None where the name gives no window (the default, K // 2); SCORE is ``max`` (the default) or another
    :data:`memory.cache.SCORES`; HEADS is ``tuned`` (the default) or ``all`` (``memory.evaluate --heads all``).

    Raises:
        ValueError: a part that is none of these.
    """
    tokens, _, rest = name.removeprefix("cache:").partition("/")
    policy, *parts = rest.split("/")
    window, score, heads = None, "max", "tuned"
    form = f"cache:K/POLICY[/wN][/SCORE][/all], in that order, SCORE one of {', '.join(CACHE_SCORES)}"
    place = 0  # parts come in the order of the form, each at most once
    for part in parts:
        if part.startswith("w") and part[1:].isdigit() and place < 1:
            window, place = int(part[1:]), 1
        elif part in CACHE_SCORES and place < 2:
            score, place = part, 2
        elif part == "all" and place < 3:
            heads, place = "all", 3
        else:
            raise ValueError(f"cache metric {name!r}: {part!r} does not fit {form}")
    if window is not None and tokens.isdigit() and not window <= int(tokens) - 2:
        raise ValueError(f"cache metric {name!r}: a window of {window} does not fit K = {tokens} (at most K - 2)")
    return tokens, policy, window, score, heads


def learned_metric_parts(name: str) -> tuple[int, int] | None:
    """``learned:K/P`` -> ``(K, P)``, the K-th of P passes; None where the name is not of that form."""
    part, _, parts = name.removeprefix("learned:").partition("/")
    if not part.isdigit() or not parts.isdigit() or not 1 <= int(part) <= int(parts):
        return None
    return int(part), int(parts)


def check_metric(chapter: str, name: str, *, where: str) -> None:
    """Refuse a metric name no run of ``chapter`` has, naming it and the accepted ones.

    Raises:
        UsageError: ``where`` names the table file.
    """
    ok = name in METRICS[chapter]
    if chapter == "lifelong" and name.startswith("learned:"):
        ok = learned_metric_parts(name) is not None
    if chapter == "memory" and name.startswith("cache:"):
        from memory.cache import POLICIES

        try:
            tokens, policy, *_ = cache_metric_parts(name)
            ok = name == "cache:full" or (tokens.isdigit() and int(tokens) >= 2 and policy in POLICIES)
        except ValueError:
            ok = False
    if not ok:
        raise UsageError(f"{where}: unknown metric {name!r} (accepted: {', '.join(METRICS[chapter])}, "
                         f"{DERIVED_METRICS[chapter]})")


def check_commands(specs: Sequence[RunSpec]) -> None:
    """Each distinct new-run command of ``specs`` (seeds aside) checked in this process by its front door's own
    ``check_arguments``, as the front door would check it: a table whose axis sets a key no config has, or a value
    of the wrong type, is refused before any run starts, naming the run.

    Raises:
        UsageError: the run and what its front door refuses.
    """
    import importlib

    seen: set[tuple[str, ...]] = set()
    for spec in specs:
        args = list(spec.arguments)
        at = args.index("--seed") if "--seed" in args else len(args)
        key = (spec.module, *args[:at], *args[at + 2:])
        if key in seen:
            continue
        seen.add(key)
        try:
            importlib.import_module(spec.module).check_arguments(args)
        except UsageError as err:
            raise UsageError(f"run {spec.run_id} of the table: {err}") from None
        if spec.after and ("after", *spec.after) not in seen:
            seen.add(("after", *spec.after))
            _check_after(spec.after)


def _check_after(after: Sequence[str]) -> argparse.Namespace:
    """The ``after`` step's arguments parsed by its module's own parser (``parser()``), as its command would be."""
    import contextlib
    import importlib
    import io

    module, *args = after
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return importlib.import_module(module).parser().parse_args(["RUN_DIR", *args])
    except SystemExit:
        why = (err.getvalue().strip().splitlines() or ["bad arguments"])[-1]
        raise UsageError(f"after: {module} {' '.join(args)}: {why}") from None


def after_trials(after: Sequence[str]) -> int | None:
    """The evaluation trials an ``after`` step asks for (its ``--trials``), or None where it keeps the run's own."""
    trials = getattr(_check_after(after), "trials", None) if after else None
    return trials if isinstance(trials, int) else None


def _flag(value: Any, *, key: str, path: Path) -> bool:
    if not isinstance(value, bool):
        raise UsageError(f"{path}: {key} takes true or false, got {value!r}")
    return value


def parse_only(items: Sequence[str]) -> dict[str, list[str]]:
    """``["strategy=finetune,tdgr", "seed=1"]`` -> ``{"strategy": ["finetune", "tdgr"], "seed": ["1"]}``.

    Raises:
        UsageError: an item without ``=`` or with no values.
    """
    out: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        vals = [v.strip() for v in values.split(",")]
        if not sep or not key.strip() or not all(vals):
            raise UsageError(f"--only {item!r}: expected KEY=VALUE[,VALUE...] with no empty value, e.g. --only "
                             "strategy=finetune,tdgr")
        out.setdefault(key.strip(), []).extend(vals)
    return out
