"""The strategy names a run can take, and where each one's class is (imported only when a run names it).

Light on purpose (no torch, no Lightning): the experiments harness checks a table's strategy names with it before
anything runs.
"""

from __future__ import annotations

import functools
import importlib.metadata
import sys
import warnings

# Strategy name -> "module:Class", imported only when named. A package adds its own under the entry-point group
# ENTRY_POINT_GROUP (see strategy_registry).
STRATEGIES: dict[str, str] = {
    "finetune": "callbacks.finetune:FinetuneStrategy",
    "multitask": "callbacks.multitask:MultitaskStrategy",
    "tdgr": "callbacks.replay.tdgr:TDGRStrategy",
    "dgr": "callbacks.replay.tdgr:DGRStrategy",
    "cril": "callbacks.replay.cril:CRILStrategy",
    "ewc": "callbacks.ewc:EWCStrategy",
    "packnet": "callbacks.packnet:PackNetStrategy",
    "l2": "callbacks.l2:L2Strategy",
}

ENTRY_POINT_GROUP = "longhorizon.strategies"


def strategy_registry() -> dict[str, str]:
    """Every strategy a run can name: :data:`STRATEGIES`, then those installed packages declare under the entry-point
    group ``longhorizon.strategies`` (``name = "module:Class"``, the class a :class:`lifelong.strategy.Strategy`).

    A package's strategy whose name is a built-in one, or an earlier package's, is left out with a warning. Read
    once for each ``sys.path``.
    """
    return dict(_registry(tuple(sys.path)))


@functools.lru_cache(maxsize=8)
def _registry(path: tuple[str, ...]) -> tuple[tuple[str, str], ...]:
    out = dict(STRATEGIES)
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in out:
            if out[ep.name] != ep.value:
                warnings.warn(f"strategy {ep.name!r} of entry point {ep.value!r} left out: the name is taken by "
                              f"{out[ep.name]!r}", stacklevel=3)
            continue
        out[ep.name] = ep.value
    return tuple(out.items())
