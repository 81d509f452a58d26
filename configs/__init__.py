"""Presets as YAML, composed in order, and the run folder every experiment writes.

The two front doors (``python -m lifelong.fit`` and ``python -m memory.fit``) share this package:

* :mod:`configs.compose` loads YAML presets, merges them in order (base, benchmark or task, strategy or method,
  size preset, command line) and turns the result into a typed dataclass, naming any bad key.
* :mod:`configs.run` creates or reopens a run folder (resolved config, checkpoints, logs, metrics) and builds the
  Lightning loggers.
* :mod:`configs.errors` holds :class:`UsageError`, which the front doors turn into exit code 2.
"""

from configs.compose import CONFIG_ROOT, compose, deep_merge, from_dict, load_yaml, parse_overrides, to_dict
from configs.errors import ConfigError, UsageError, check_choice, check_resume_overrides
from configs.run import RunFolder, make_loggers, quiet_library_notices, write_json_atomic

__all__ = [
    "CONFIG_ROOT",
    "ConfigError",
    "RunFolder",
    "UsageError",
    "check_choice",
    "check_resume_overrides",
    "compose",
    "deep_merge",
    "from_dict",
    "load_yaml",
    "make_loggers",
    "parse_overrides",
    "quiet_library_notices",
    "to_dict",
    "write_json_atomic",
]
