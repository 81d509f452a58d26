"""Presets as YAML, composed in order, and the run folder every experiment writes.

The two front doors (``python -m lifelong.fit`` and ``python -m memory.fit``) share this package:

* :mod:`configs.compose` loads YAML presets, merges them in order (base, benchmark or task, strategy or method,
  size preset, command line) and turns the result into a typed dataclass, naming any bad key.
* :mod:`configs.run` creates or reopens a run folder (resolved config, checkpoints, logs, metrics) and builds the
  Lightning loggers.
* :mod:`configs.kernel` is what both chapters' runs stand on: process set-up, the Trainer factory, the one seed
  derivation and the exit-code policy (:class:`UsageError` of :mod:`configs.errors` is exit code 2).
* :mod:`configs.integrity` checks run-folder files that may have been damaged from outside (:class:`DamagedFileError`),
  and :mod:`configs.resume` picks the point ``--resume`` continues from (``--from-previous``: an earlier one).
"""

from configs.compose import CONFIG_ROOT, compose, deep_merge, from_dict, load_yaml, parse_overrides, to_dict
from configs.errors import (
    ConfigError,
    OptionError,
    UsageError,
    check_choice,
    check_owned_overrides,
    check_resume_overrides,
    check_seeds,
    comma_items,
    float_option,
    int_option,
)
from configs.integrity import DamagedFileError
from configs.resume import resume_point
from configs.run import RunFolder, make_dir, make_loggers, quiet_library_notices, write_json_atomic

__all__ = [
    "CONFIG_ROOT",
    "ConfigError",
    "DamagedFileError",
    "OptionError",
    "RunFolder",
    "UsageError",
    "check_choice",
    "check_owned_overrides",
    "check_resume_overrides",
    "check_seeds",
    "comma_items",
    "compose",
    "deep_merge",
    "float_option",
    "from_dict",
    "int_option",
    "load_yaml",
    "make_dir",
    "make_loggers",
    "parse_overrides",
    "quiet_library_notices",
    "resume_point",
    "to_dict",
    "write_json_atomic",
]
