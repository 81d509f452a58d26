"""The annotation tool's hold on one dataset folder: read a demonstration's pairs, change them safely, time the work.

Every change goes through :func:`memory.data.annotations.set_trajectory_pairs` (the side file ``annotations.json`` that
the loader merges, written atomically under the memory core's lock), so the tool never rewrites the big array files and
a crash leaves either the old or the new side file. On top of that this store keeps its own exclusive lock
(``annotate.lock``) around each read-check-write, which makes every change a compare-and-set: adding or removing one
pair applies to the pairs as they are on disk at that moment (two tabs adding pairs both keep theirs), and replacing the
whole set (``put``) is refused with :class:`Conflict` when the set changed since the client last saw it (its
``version``, a hash of the pairs). Nothing here takes a path from a client: the folder is fixed when the store opens,
and every demonstration index, timestep and duration is checked before use.

Time is kept beside the dataset in ``annotation_times.json`` (atomic, under the same lock), per trajectory:
``annotation_seconds`` (time a person spent on the demonstration in the tool) and ``collection_seconds`` (time taken
to record it in play mode). It is a file of its own so :func:`memory.data.annotations.compact_annotations`, which
folds and removes the side file, keeps the times.
"""

from __future__ import annotations

import bisect
import contextlib
import hashlib
import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from configs.run import write_json_atomic
from memory.data.annotations import append_trajectory, file_lock, set_trajectory_pairs
from memory.data.format import MANIFEST, DatasetError, check_pairs
from memory.data.reader import load_dataset, read_annotations

TIMES = "annotation_times.json"
TIMES_FORMAT = "longhorizon.memory.annotation_times"
LOCK = "annotate.lock"
# The most seconds one time report may add: the page reports every few seconds, so more is a bug or a forged request.
MAX_REPORT_SECONDS = 600.0


class RequestError(ValueError):
    """A request the store refuses; ``status`` is the HTTP status the server answers with (the message says why)."""

    status = 400


class NotFound(RequestError):
    """A demonstration, timestep or pair that does not exist."""

    status = 404


class Conflict(RequestError):
    """The demonstration changed since the client last saw it (another tab or writer); nothing was written."""

    status = 409


def pairs_version(pairs: Sequence[Sequence[int]] | None) -> str:
    """A short hash of a demonstration's pair set (``None``: unannotated), the version a client edits against."""
    body = json.dumps(None if pairs is None else sorted([int(p), int(q)] for p, q in pairs))
    return hashlib.sha256(body.encode()).hexdigest()[:16]


def _as_int(value: Any, what: str) -> int:
    # bool is an int in Python; a client sending true for a timestep is a bug, not timestep 1
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise RequestError(f"{what} must be an integer, got {value!r}")
    if not -(2**63) <= int(value) < 2**63:
        raise RequestError(f"{what} is out of range, got {value}")
    return int(value)


class _TrajectoryColumn:
    """The trajectory column of a ``[K, 3]`` pairs table as a sequence, for :func:`bisect.bisect_left`."""

    def __init__(self, table: np.ndarray) -> None:
        self.table = table

    def __len__(self) -> int:
        return len(self.table)

    def __getitem__(self, k: int) -> int:
        return int(self.table[k, 0])


class AnnotationStore:
    """One dataset folder opened for annotation.

    Args:
        root: the dataset folder (memory core format, with or without pairs).
        verify: recompute the array checksums when opening (reads every file once).
        writable: require a writable folder (False: only read, e.g. for the summary).

    Raises:
        memory.data.format.DatasetError: the folder is not a valid dataset.
        PermissionError: ``writable`` and the folder is not writable (the side file could not be saved).
    """

    def __init__(self, root: str | Path, *, verify: bool = False, writable: bool = True) -> None:
        self.root = Path(root).resolve()
        self.verify = verify
        self.ds = load_dataset(self.root, verify=verify)
        if writable and not os.access(self.root, os.W_OK):
            raise PermissionError(f"{self.root}: not writable, so annotations could not be saved there")
        self._stamp: tuple[int, int] | None = None
        self._load_base()

    # ------------------------------------------------------------------------------------------- the dataset

    def _manifest_stamp(self) -> tuple[int, int]:
        st = (self.root / MANIFEST).stat()
        return st.st_mtime_ns, st.st_size

    def _load_base(self) -> None:
        """The pairs and flags in the array files (before the side file), read straight from the format.

        The pairs table is memory-mapped and searched by trajectory (it is sorted by trajectory), so a dataset with
        millions of pairs (Searing Spotlights: every earlier step of every step) costs no copy of it here.
        """
        arrays = self.ds.manifest["arrays"]
        spec = arrays["pairs"]
        rows = int(spec["shape"][0])
        self._base_pairs = (
            np.memmap(self.root / spec["file"], dtype=np.int64, mode="r", shape=(rows, 3))
            if rows else np.zeros((0, 3), np.int64)
        )
        spec = arrays["annotated"]
        self._base_annotated = np.fromfile(self.root / spec["file"], dtype=np.bool_)
        self._stamp = self._manifest_stamp()

    def _base_rows(self, i: int) -> np.ndarray:
        column = _TrajectoryColumn(self._base_pairs)
        return self._base_pairs[bisect.bisect_left(column, i) : bisect.bisect_left(column, i + 1), 1:]

    def refresh(self) -> None:
        """Reopen the dataset if its manifest changed (a demonstration appended, the side file compacted)."""
        if self._manifest_stamp() != self._stamp:
            self.ds = load_dataset(self.root, verify=False)
            self._load_base()

    def __len__(self) -> int:
        return len(self.ds)

    def check_demo(self, i: Any) -> int:
        """The demonstration index ``i``, checked against the dataset.

        Raises:
            NotFound: naming the index and the valid range.
        """
        i = _as_int(i, "demonstration index")
        if not 0 <= i < len(self.ds):
            raise NotFound(f"demonstration {i} does not exist: the dataset has {len(self.ds)} "
                           f"(0 to {len(self.ds) - 1})")
        return i

    def length(self, i: int) -> int:
        """Number of steps of demonstration ``i``."""
        return int(self.ds.lengths[self.check_demo(i)])

    def check_step(self, i: int, t: Any) -> int:
        """Timestep ``t`` of demonstration ``i``, checked against its length."""
        t = _as_int(t, "timestep")
        n = self.length(i)
        if not 0 <= t < n:
            raise NotFound(f"demonstration {i} has no timestep {t}: it has {n} steps (0 to {n - 1})")
        return t

    def observation(self, i: int, t: int) -> np.ndarray:
        """The stored observation ``o_t`` of demonstration ``i``."""
        t = self.check_step(i, t)
        return self.ds.observations[int(self.ds.offsets[i]) + t].numpy()

    def actions(self, i: int) -> list[int]:
        """The actions of demonstration ``i``."""
        start, n = int(self.ds.offsets[self.check_demo(i)]), self.length(i)
        return self.ds.actions[start : start + n].tolist()

    # --------------------------------------------------------------------------------------------- the pairs

    def _side(self) -> dict[str, Any]:
        return read_annotations(self.root)["trajectories"]

    def _pairs_from(self, side: dict[str, Any], i: int) -> list[list[int]] | None:
        entry = side.get(str(i))
        if entry is not None:
            pairs = entry.get("pairs") if isinstance(entry, dict) else None
            return None if pairs is None else sorted([int(p), int(q)] for p, q in pairs)
        if not bool(self._base_annotated[i]):
            return None
        return sorted(self._base_rows(i).tolist())

    def pairs(self, i: int) -> list[list[int]] | None:
        """The pairs of demonstration ``i`` as saved now (``None``: unannotated)."""
        i = self.check_demo(i)
        self.refresh()
        return self._pairs_from(self._side(), i)

    def annotated_flags(self) -> list[bool]:
        """For every demonstration, whether it carries annotations, as saved now."""
        self.refresh()
        flags = self._base_annotated.astype(bool).tolist()
        for key, entry in self._side().items():
            with contextlib.suppress(ValueError, IndexError):
                flags[int(key)] = isinstance(entry, dict) and entry.get("pairs") is not None
        return flags

    def _check_pair(self, i: int, p: Any, q: Any) -> tuple[int, int]:
        p, q = _as_int(p, "p"), _as_int(q, "q")
        n = self.length(i)
        try:
            check_pairs([[p, q]], n, trajectory=i)
        except DatasetError as err:
            raise RequestError(f"refused: {err} (a pair needs 0 <= p <= q < {n})") from None
        return p, q

    def _locked(self) -> contextlib.AbstractContextManager[None]:
        return file_lock(self.root / LOCK)

    def _write(self, i: int, pairs: list[list[int]] | None) -> None:
        try:
            set_trajectory_pairs(self.root, i, pairs, editor="memory.annotate")
        except DatasetError as err:  # validated above; this is the core's second line of defence
            raise RequestError(f"refused: {err}") from None

    def add_pair(self, i: Any, p: Any, q: Any) -> bool:
        """Add ``(p, q)`` to demonstration ``i`` (which becomes annotated). Returns False if it was there already."""
        i = self.check_demo(i)
        p, q = self._check_pair(i, p, q)
        with self._locked():
            self.refresh()
            current = self._pairs_from(self._side(), i) or []
            if [p, q] in current:
                return False
            self._write(i, sorted([*current, [p, q]]))
        return True

    def remove_pair(self, i: Any, p: Any, q: Any) -> None:
        """Remove ``(p, q)`` from demonstration ``i``; removing its last pair makes it unannotated again.

        Raises:
            Conflict: the pair is not there (removed elsewhere, or never added).
        """
        i = self.check_demo(i)
        p, q = self._check_pair(i, p, q)
        with self._locked():
            self.refresh()
            current = self._pairs_from(self._side(), i)
            if current is None or [p, q] not in current:
                raise Conflict(f"demonstration {i} has no pair ({p}, {q}) to remove (it has {current or 'none'})")
            rest = [pair for pair in current if pair != [p, q]]
            self._write(i, rest or None)

    def put_pairs(self, i: Any, pairs: Sequence[Sequence[Any]] | None, *, base: str) -> None:
        """Replace the pairs of demonstration ``i`` (``None``: unannotated, ``[]``: annotated, needs no memory).

        Args:
            i: demonstration index.
            pairs: the new set.
            base: the :func:`pairs_version` the client's change was made against.

        Raises:
            RequestError: a bad pair (named) or a malformed set.
            Conflict: the saved pairs are no longer those of ``base``.
        """
        i = self.check_demo(i)
        new = None
        if pairs is not None:
            if not isinstance(pairs, (list, tuple)):
                raise RequestError(f"pairs must be a list of [p, q] or null, got {pairs!r}")
            new = []
            for pair in pairs:
                if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                    raise RequestError(f"every pair must be [p, q], got {pair!r}")
                new.append(list(self._check_pair(i, *pair)))
            new = sorted({tuple(pair) for pair in new})
            new = [list(pair) for pair in new]
        with self._locked():
            self.refresh()
            current = self._pairs_from(self._side(), i)
            if pairs_version(current) != base:
                raise Conflict(
                    f"demonstration {i} changed since this page loaded it (saved now: {current}); reloaded, not saved"
                )
            self._write(i, new)

    # ---------------------------------------------------------------------------------------------- the times

    def read_times(self) -> dict[str, dict[str, float]]:
        """``{trajectory: {"annotation_seconds": s, "collection_seconds": s}}`` as saved."""
        path = self.root / TIMES
        if not path.is_file():
            return {}
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise DatasetError(f"{path}: not valid JSON ({err})") from None
        return data.get("trajectories", {}) if isinstance(data, dict) else {}

    def _add_time(self, i: int, key: str, seconds: float) -> float:
        with self._locked():
            times = self.read_times()
            entry = times.setdefault(str(i), {})
            entry[key] = round(float(entry.get(key, 0.0)) + seconds, 3)
            entry["updated"] = time.time()
            write_json_atomic(self.root / TIMES, {"format": TIMES_FORMAT, "version": 1, "trajectories": times})
            return entry[key]

    def add_annotation_time(self, i: Any, seconds: Any) -> float:
        """Add ``seconds`` of annotation work on demonstration ``i``; returns its total.

        Raises:
            RequestError: ``seconds`` is not a number in ``[0, MAX_REPORT_SECONDS]``.
        """
        i = self.check_demo(i)
        if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds):
            raise RequestError(f"seconds must be a finite number, got {seconds!r}")
        if not 0 <= seconds <= MAX_REPORT_SECONDS:
            raise RequestError(f"seconds must be in [0, {MAX_REPORT_SECONDS:g}] per report, got {seconds}")
        return self._add_time(i, "annotation_seconds", float(seconds))

    def annotation_seconds(self, i: int) -> float:
        """Total annotation time saved for demonstration ``i``."""
        return float(self.read_times().get(str(self.check_demo(i)), {}).get("annotation_seconds", 0.0))

    def append_demonstration(
        self, observations: np.ndarray, actions: np.ndarray, *, seed: int, success: bool, collection_seconds: float
    ) -> int:
        """Append a recorded demonstration (unannotated) and its collection time; returns its index."""
        with self._locked():
            i = append_trajectory(self.root, observations, actions, None, seed=seed, success=success)
        self.refresh()
        self._add_time(i, "collection_seconds", float(collection_seconds))
        return i
