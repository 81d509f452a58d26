"""The thesis' claims about a table, as data: each an ordering or a closeness of two cells, checked on the measured
runs and reported as holds / does not hold with the numbers (``claims:`` in a table file).

A claim names two sides, each a cell (axis values, optionally a ``metric`` other than the claim's and a ``table``
other than this one, at the same preset) or, for ``near``, a number in percent::

    claims:
      - {claim: "t-DGR above DGR", above: [{strategy: tdgr}, {strategy: dgr}]}
      - {claim: "PackNet forgets about nothing", metric: forgetting, near: [{strategy: packnet}, 0], within: 5}
      - {claim: "PackNet far below its CW10 result", above: [{strategy: packnet, table: cw10}, {strategy: packnet}]}

``above`` holds when the first side's mean is higher and Welch's t-test gives p < 0.1 (the thesis' 90% intervals);
a higher mean without that (or with one seed a side) is reported as holding in the means only; ``below`` is the
same with a lower mean (forgetting, a cost). Two sides in the same row (two metrics of the same runs, such as a
run's first and second pass) are compared by the paired t-test over the seeds both have. ``at_least``
holds unless the second side is higher with p < 0.1 (a lower mean within the noise is said so). ``near`` holds
when the means differ by at most ``within`` percentage points. The second side may be a number (percent): then
the first side's mean is compared with it directly. A side without a measured run leaves the claim
"not measured yet".
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from configs.errors import UsageError
from configs.stats import paired_p, welch_p

SIGNIFICANCE = 0.1  # p below this: the difference is outside the 90% intervals' noise
KINDS = ("above", "below", "at_least", "near")


@dataclass(frozen=True)
class Side:
    """One side of a claim: a cell (``axes`` of ``table``'s row, ``metric``) or a fixed number (percent)."""

    axes: dict[str, Any] = field(default_factory=dict)
    metric: str = ""
    table: str | None = None
    value: float | None = None

    def describe(self, own_table: str) -> str:
        if self.value is not None:
            return f"{self.value:g}"
        where = "" if self.table in (None, own_table) else f" ({self.table})"
        return ", ".join(f"{k}={v}" for k, v in self.axes.items()) + where


@dataclass(frozen=True)
class Claim:
    text: str
    kind: str
    sides: tuple[Side, Side]
    within: float | None = None  # near: percentage points


def parse_claims(raw: Any, *, where: str, metrics: Sequence[str], axes: Mapping[str, Sequence[Any]]) -> list[Claim]:
    """The ``claims:`` list of a table file, checked.

    Raises:
        UsageError: a malformed claim, naming it and what is accepted.
    """
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise UsageError(f"{where}: claims: a list of {{claim: TEXT, {'|'.join(KINDS)}: [SIDE, SIDE], ...}}")
    out = []
    for i, item in enumerate(raw):
        name = item.get("claim") if isinstance(item, Mapping) else None
        label = f"{where}: claim {i + 1}" + (f" ({name!r})" if name else "")
        if not isinstance(item, Mapping) or not isinstance(name, str) or not name.strip():
            raise UsageError(f"{label}: needs a text, as {{claim: TEXT, ...}}")
        unknown = sorted(set(item) - {"claim", "metric", "within", *KINDS})
        if unknown:
            raise UsageError(f"{label}: unknown key {unknown[0]!r} (accepted: claim, metric, within, "
                             f"{', '.join(KINDS)})")
        kinds = [k for k in KINDS if k in item]
        if len(kinds) != 1:
            raise UsageError(f"{label}: give exactly one of {', '.join(KINDS)}")
        kind = kinds[0]
        metric = str(item.get("metric") or metrics[0])
        pair = item[kind]
        if not isinstance(pair, list) or len(pair) != 2:
            raise UsageError(f"{label}: {kind} takes two sides, [SIDE, SIDE]")
        sides = tuple(_side(s, label=label, metric=metric, axes=axes, number_ok=j == 1) for j, s in enumerate(pair))
        within = item.get("within")
        if kind == "near" and not (isinstance(within, (int, float)) and within >= 0):
            raise UsageError(f"{label}: near needs within: the largest gap that still holds, in percentage points "
                             f"(>= 0), got {within!r}")
        if kind != "near" and within is not None:
            raise UsageError(f"{label}: within goes with near, not {kind}")
        out.append(Claim(text=name.strip(), kind=kind, sides=sides,  # type: ignore[arg-type]
                         within=None if within is None else float(within)))
    return out


def _side(raw: Any, *, label: str, metric: str, axes: Mapping[str, Sequence[Any]], number_ok: bool) -> Side:
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        if not number_ok:
            raise UsageError(f"{label}: a number can only be the second side")
        return Side(value=float(raw), metric=metric)
    if not isinstance(raw, Mapping) or not raw:
        raise UsageError(f"{label}: a side is a mapping of axis values (with metric: and table: if needed)")
    table = raw.get("table")
    cell = {k: v for k, v in raw.items() if k not in ("metric", "table")}
    if table is None:
        bad = [k for k in cell if k not in axes]
        if bad:
            raise UsageError(f"{label}: {bad[0]!r} is not an axis of the table (axes: {', '.join(axes)})")
    return Side(axes=cell, metric=str(raw.get("metric") or metric), table=None if table is None else str(table))


def metrics_of_table(claims: Sequence[Claim], table: str, own: str) -> list[str]:
    """The metrics the claims read from ``table``'s rows (``own``: the claims' own table)."""
    out: list[str] = []
    for c in claims:
        for s in c.sides:
            if s.value is None and (s.table or own) == table and s.metric not in out:
                out.append(s.metric)
    return out


def other_tables(claims: Sequence[Claim], own: str) -> list[str]:
    return sorted({s.table for c in claims for s in c.sides if s.table not in (None, own)})


def same_row(claim: Claim, own: str) -> bool:
    """Whether both sides of a claim are one row's runs (two metrics of the same runs): paired by seed."""
    a, b = claim.sides
    return b.value is None and a.axes == b.axes and (a.table or own) == (b.table or own)


def evaluate(claims: Sequence[Claim], own: str,
             cells: Callable[[Side], Mapping[str, float] | None]) -> list[dict[str, Any]]:
    """Each claim's verdict with the numbers: ``cells(side)`` gives a side's value (a fraction) for each seed, or
    None where the side's row is not among the rows reported (left out by ``--only`` or ``--seeds``). ``test`` in
    each verdict says how its p-value was taken: ``welch`` between two rows, ``paired`` within one."""
    out = []
    for c in claims:
        by_seed = [{"": s.value / 100} if s.value is not None else cells(s) for s in c.sides]
        a, b = (None if v is None else list(v.values()) for v in by_seed)
        fixed = c.sides[1].value is not None
        paired = same_row(c, own)
        row: dict[str, Any] = {"claim": c.text, "kind": c.kind,
                               "sides": [s.describe(own) for s in c.sides], "metrics": [s.metric for s in c.sides],
                               "means": [None, None], "seeds": [0 if v is None else len(v) for v in by_seed],
                               "p": None, "test": None if fixed else "paired" if paired else "welch",
                               "fixed": fixed, "verdict": "not measured yet"}
        if a is None or b is None:
            row["verdict"] = "not in the runs selected (--only, --seeds)"
        elif a and b:
            ma, mb = sum(a) / len(a), sum(b) / len(b)
            row["means"] = [ma, mb]
            if fixed:
                p = None
            elif paired:  # the seeds both sides have, in one order
                seeds = [k for k in by_seed[0] if k in by_seed[1]]
                p = paired_p([by_seed[0][k] for k in seeds], [by_seed[1][k] for k in seeds])
            else:
                p = welch_p(a, b)
            row["p"] = p
            significant = p is not None and p < SIGNIFICANCE
            if c.kind in ("above", "below"):
                if (ma <= mb) if c.kind == "above" else (ma >= mb):
                    row["verdict"] = "does not hold"
                elif significant or fixed:
                    row["verdict"] = "holds"
                else:
                    row["verdict"] = "holds in the means only"
            elif c.kind == "at_least":
                if ma >= mb:
                    row["verdict"] = "holds"
                elif significant or fixed:
                    row["verdict"] = "does not hold"
                else:
                    row["verdict"] = "holds within the noise (a lower mean)"
            else:
                row["verdict"] = "holds" if abs(ma - mb) * 100 <= (c.within or 0.0) + 1e-9 else "does not hold"
        out.append(row)
    return out


def sentence(row: Mapping[str, Any]) -> str:
    """One line of the report: the claim, its verdict and the numbers."""
    if row["means"][0] is None:
        return f"{row['claim']}: **{row['verdict']}**."
    ma, mb = (100 * m for m in row["means"])
    p = row["p"]
    stats = f"{ma:.1f} against {mb:.1f}" + (f", p = {p:.3f}" if p is not None else "")
    if p is not None and row.get("test") == "paired":
        stats += " paired"
    seeds = str(row["seeds"][0]) if row.get("fixed") else "/".join(str(n) for n in row["seeds"])
    return f"{row['claim']}: **{row['verdict']}** ({stats}; seeds {seeds})."
