"""Shared test setup: under pytest-xdist (the README runs ``-n 2``) every worker, and every run a test starts, takes
one thread, so the two workers share two cores instead of each spreading over both."""

from __future__ import annotations

import os

if os.environ.get("PYTEST_XDIST_WORKER"):  # set before any test module imports torch; subprocesses inherit it
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")
