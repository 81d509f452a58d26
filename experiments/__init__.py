"""Experiments as code: the thesis' tables as data (``configs/experiments/*.yaml``), run on Ray, reported as the
thesis reports them (``python -m experiments``).

* :mod:`experiments.table`: a table file -> its runs (:class:`RunSpec`, each a front-door command).
* :mod:`experiments.state`: where each run stands, read from its run folder.
* :mod:`experiments.runner`: every run a Ray task (embedded Ray, or a cluster with ``--address``).
* :mod:`experiments.report`: mean +- 90% interval, Welch's t-test, the thesis' values; markdown, JSON, figure.
* :mod:`experiments.records`: finished runs copied into ``docs/results`` without checkpoints or machine paths.
"""

from experiments.table import RunSpec, Table, load_table, table_names

__all__ = ["RunSpec", "Table", "load_table", "table_names"]
