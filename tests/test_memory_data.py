"""memory.data: the dataset format round trip, validation errors naming trajectory and pair, annotation edits,
ablation transforms, and cached parallel generation."""

from __future__ import annotations

import json
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from memory.data import generation
from memory.data.ablations import keep_annotated_fraction, perturb_pairs
from memory.data.annotations import append_trajectory, compact_annotations, set_trajectory_pairs
from memory.data.format import SEED_STRIDE, DatasetError, manifest_checksum, sha256_file
from memory.data.generation import cache_key, generate_dataset
from memory.data.reader import load_dataset, read_annotations
from memory.data.writer import DatasetWriter


def _write(root: Path, *, m: int = 6, obs_shape=(7, 7, 3), seed: int = 0, pairs_fn=None) -> list[dict]:
    rng = np.random.default_rng(seed)
    trajs = []
    with DatasetWriter(root, task="hallway", obs_shape=obs_shape, num_actions=7, env_kwargs={"length": 3}) as w:
        for i in range(m):
            length = int(rng.integers(3, 12))
            obs = rng.integers(0, 5, size=(length, *obs_shape), dtype=np.uint8)
            act = rng.integers(0, 7, size=length)
            pairs = pairs_fn(i, length) if pairs_fn else np.array([[0, length - 1], [1, length - 1]])
            w.add(obs, act, pairs, seed=100 + i)
            trajs.append({"obs": obs, "act": act, "pairs": pairs, "length": length})
    return trajs


def _rewrite_array(root: Path, name: str, values: np.ndarray) -> None:
    """Replace one array file and fix the manifest's sizes and checksums (a consistent but semantically bad file)."""
    manifest = json.loads((root / "manifest.json").read_text())
    spec = manifest["arrays"][name]
    values = np.ascontiguousarray(values, dtype=np.dtype(spec["dtype"]))
    (root / spec["file"]).write_bytes(values.tobytes())
    spec["shape"] = list(values.shape)
    spec["sha256"] = sha256_file(root / spec["file"])
    manifest["checksum"] = manifest_checksum(manifest)
    (root / "manifest.json").write_text(json.dumps(manifest))


def test_round_trip_and_padded_batches(tmp_path):
    trajs = _write(tmp_path / "ds")
    ds = load_dataset(tmp_path / "ds")
    assert len(ds) == 6 and ds.obs_shape == (7, 7, 3) and ds.num_actions == 7 and ds.env_kwargs == {"length": 3}
    for i, t in enumerate(trajs):
        ep = ds.episode(i)
        assert torch.equal(ep["observation"], torch.from_numpy(t["obs"]))
        assert torch.equal(ep["action"], torch.from_numpy(t["act"]))
        assert ds.pairs_of(i).tolist() == sorted(t["pairs"].tolist())
        assert int(ds.seeds[i]) == 100 + i
    batch = ds.collate([1, 3])
    longest = max(trajs[1]["length"], trajs[3]["length"])  # padded to this batch's longest, not the dataset's
    assert batch["observation"].shape == (2, longest, 7, 7, 3)
    assert batch["length"].tolist() == [trajs[1]["length"], trajs[3]["length"]]
    short = int(batch["length"].min())
    row = int(batch["length"].argmin())
    assert (batch["observation"][row, short:] == 0).all() and (batch["action"][row, short:] == 0).all()
    assert batch["pair_count"].tolist() == [2, 2] and batch["annotated"].all()
    train, val = ds.split(0.34, seed=0)
    assert len(val) == 2 and len(set(train.tolist()) | set(val.tolist())) == 6


def test_frames_of_any_shape_fit(tmp_path):
    """Memory Gym's 84x84 RGB frames use the same format."""
    _write(tmp_path / "rgb", m=2, obs_shape=(84, 84, 3))
    ds = load_dataset(tmp_path / "rgb")
    assert ds.collate([0, 1])["observation"].shape[2:] == (84, 84, 3)


def test_writer_refuses_bad_pairs_naming_trajectory_and_pair(tmp_path):
    with pytest.raises(DatasetError, match=r"trajectory 2, pair \(5, 1\): p > q"):
        _write(tmp_path / "bad", pairs_fn=lambda i, n: np.array([[5, 1]]) if i == 2 else np.array([[0, 1]]))
    assert not (tmp_path / "bad").exists()  # nothing half-written left behind


def test_load_names_trajectory_and_pair(tmp_path):
    root = tmp_path / "ds"
    trajs = _write(root)
    pairs = load_dataset(root).pairs.numpy().copy()
    row = int(np.nonzero(pairs[:, 0] == 4)[0][0])
    pairs[row, 1], pairs[row, 2] = 7, 2
    _rewrite_array(root, "pairs", pairs)
    with pytest.raises(DatasetError, match=r"trajectory 4, pair \(7, 2\): p > q"):
        load_dataset(root)
    pairs[row, 1], pairs[row, 2] = 0, trajs[4]["length"]
    _rewrite_array(root, "pairs", pairs)
    with pytest.raises(DatasetError, match=rf"trajectory 4, pair \(0, {trajs[4]['length']}\): q >= trajectory length"):
        load_dataset(root)


def test_load_detects_corruption(tmp_path):
    root = tmp_path / "ds"
    _write(root)
    obs = root / "observations.bin"
    raw = bytearray(obs.read_bytes())
    raw[10] ^= 0xFF
    obs.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match="checksum"):
        load_dataset(root)
    load_dataset(root, verify=False)  # same size: structurally fine
    obs.write_bytes(bytes(raw[:-5]))
    with pytest.raises(DatasetError, match="observations.bin holds"):
        load_dataset(root, verify=False)
    (root / "manifest.json").unlink()
    with pytest.raises(DatasetError, match="no manifest.json"):
        load_dataset(root)


def test_load_names_bad_action(tmp_path):
    root = tmp_path / "ds"
    trajs = _write(root)
    actions = np.concatenate([t["act"] for t in trajs])
    actions[trajs[0]["length"] + 2] = 9
    _rewrite_array(root, "actions", actions)
    with pytest.raises(DatasetError, match=r"trajectory 1, step 2: action 9 not in \[0, 7\)"):
        load_dataset(root)


def test_annotation_edits_merge_atomically_and_compact(tmp_path):
    root = tmp_path / "ds"
    trajs = _write(root)
    set_trajectory_pairs(root, 2, [[0, 2], [1, 2], [0, 2]], seconds=4.5)
    set_trajectory_pairs(root, 3, None)
    with pytest.raises(DatasetError, match=r"trajectory 1, pair \(3, 0\): p > q"):
        set_trajectory_pairs(root, 1, [[3, 0]])
    with pytest.raises(DatasetError, match="out of range"):
        set_trajectory_pairs(root, 99, [[0, 0]])
    ds = load_dataset(root)
    assert ds.pairs_of(2).tolist() == [[0, 2], [1, 2]]
    assert len(ds.pairs_of(3)) == 0 and not bool(ds.annotated[3])
    assert ds.pairs_of(1).tolist() == sorted(trajs[1]["pairs"].tolist())  # untouched
    assert read_annotations(root)["trajectories"]["2"]["seconds"] == 4.5
    # Two writers at once (two browser tabs): every edit survives.
    threads = [threading.Thread(target=set_trajectory_pairs, args=(root, i % 6, [[0, 1]])) for i in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(read_annotations(root)["trajectories"]) == [str(i) for i in range(6)]
    before = load_dataset(root)
    compact_annotations(root)
    assert not (root / "annotations.json").exists()
    after = load_dataset(root)
    assert torch.equal(before.pairs, after.pairs) and torch.equal(before.annotated, after.annotated)


def test_keep_annotated_fraction_keeps_the_stated_fraction(tmp_path):
    root = tmp_path / "ds"
    _write(root, m=1000, obs_shape=(2, 2, 3))
    ds = load_dataset(root)
    for fraction, expected in [(0.1, 100), (0.001, 1), (0.01, 10), (1.0, 1000)]:
        out, realised = keep_annotated_fraction(ds, fraction, seed=3)
        assert int(out.annotated.sum()) == expected and realised == pytest.approx(expected / 1000)
        kept = set(torch.nonzero(out.annotated).flatten().tolist())
        assert set(out.pairs[:, 0].tolist()) == kept
    a, _ = keep_annotated_fraction(ds, 0.1, seed=3)
    b, _ = keep_annotated_fraction(ds, 0.1, seed=3)
    c, _ = keep_annotated_fraction(ds, 0.1, seed=4)
    assert torch.equal(a.annotated, b.annotated) and not torch.equal(a.annotated, c.annotated)


def test_perturb_pairs_noise_statistics(tmp_path):
    root = tmp_path / "ds"
    _write(root, m=400, obs_shape=(2, 2, 3),
           pairs_fn=lambda i, n: np.array([[max(0, n // 2 - k), n - 1] for k in range(3)]))
    ds = load_dataset(root)
    out, stats = perturb_pairs(ds, 2.0, seed=0)
    assert abs(stats["p_shift_mean"]) < 0.2 and stats["p_shift_std"] == pytest.approx(2.0, abs=0.2)
    p, q = out.pairs[:, 1], out.pairs[:, 2]
    assert (p >= 0).all() and (p <= q).all()
    assert torch.equal(torch.unique(q), torch.unique(ds.pairs[:, 2]))  # q untouched
    out_q, _ = perturb_pairs(ds, 2.0, seed=0, perturb_q=True)
    lengths = ds.lengths[out_q.pairs[:, 0]]
    assert (out_q.pairs[:, 2] < lengths).all() and (out_q.pairs[:, 1] <= out_q.pairs[:, 2]).all()
    assert not torch.equal(out_q.pairs, out.pairs)
    same, stats0 = perturb_pairs(ds, 0.0, seed=0)
    assert same is ds and stats0["changed"] == 0.0


def test_generate_caches_and_rebuilds_corrupt_cache(tmp_path, monkeypatch):
    kwargs = dict(n=6, seed=5, env_kwargs={"length": 2}, cache_dir=tmp_path, progress=False)
    ds = generate_dataset("hallway", workers=0, **kwargs)
    assert len(ds) == 6 and ds.success.all() and len(ds.pairs) > 0
    assert ds.seeds.tolist() == [5 * SEED_STRIDE + i for i in range(6)]
    root = ds.root
    calls = []
    real = generation._produce
    monkeypatch.setattr(generation, "_produce", lambda job: calls.append(job) or real(job))
    again = generate_dataset("hallway", workers=0, **kwargs)
    assert again.root == root and calls == []  # cache hit
    (root / "actions.bin").write_bytes(b"\0" * 8)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rebuilt = generate_dataset("hallway", workers=0, **kwargs)
    assert len(calls) == 6 and any("rebuilding" in str(w.message) for w in caught)
    assert torch.equal(rebuilt.actions, ds.actions)
    other = generate_dataset("hallway", workers=0, **{**kwargs, "env_kwargs": {"length": 3}})
    assert other.root != root  # settings are part of the key


def test_generation_for_a_background_log_writes_a_line_at_every_tenth(tmp_path, capsys):
    generate_dataset("hallway", n=20, seed=1, env_kwargs={"length": 2}, cache_dir=tmp_path, workers=0,
                     progress="lines")
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("[memory] expert")]
    assert [ln.split(": ")[1].split(",")[0] for ln in lines] == [f"{i}/20" for i in range(2, 21, 2)]


def test_progress_lines_come_at_each_tenth_of_uneven_steps_and_at_the_end():
    import io

    from configs.run import ProgressLines

    out = io.StringIO()
    meter = ProgressLines(100, "evaluating (hallway)", stream=out)
    for n in [16] * 6 + [4]:  # waves of 16, the last one short
        meter.update(n)
    shown = [ln.split(": ")[1].split(",")[0] for ln in out.getvalue().splitlines()]
    assert shown == ["16/100", "32/100", "48/100", "64/100", "80/100", "96/100", "100/100"]
    out.truncate(0)
    out.seek(0)
    meter = ProgressLines(1000, "expert demonstrations (hallway)", stream=out)
    for _ in range(1000):
        meter.update(1)
    assert len(out.getvalue().splitlines()) == 10


def test_a_second_generation_of_the_same_dataset_waits_and_reuses_the_first(tmp_path, monkeypatch):
    """Runs started side by side on one uncached dataset generate it once: the second waits for the first's lock."""
    import fcntl
    import threading

    kwargs = dict(n=3, seed=2, env_kwargs={"length": 2}, cache_dir=tmp_path, progress=False)
    key, what = cache_key("hallway", n=3, seed=2, env_kwargs={"length": 2})
    name = f"hallway-n3-s2-{key}"
    calls = []
    real = generation._produce
    monkeypatch.setattr(generation, "_produce", lambda job: calls.append(job) or real(job))
    result = {}
    with open(tmp_path / f".{name}.lock", "a+") as lock:  # another run is generating this dataset
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        waiter = threading.Thread(target=lambda: result.update(ds=generate_dataset("hallway", workers=0, **kwargs)))
        waiter.start()
        waiter.join(timeout=1.0)
        assert waiter.is_alive() and not calls  # blocked before looking at the cache
        # The other run finishes: its dataset is in place when the lock is released.
        done = generation._load_or_generate("hallway", tmp_path / name, key, what, n=3, seed=2,
                                            env_kwargs={"length": 2}, workers=0, progress=False, num_actions=None)
        assert len(calls) == 3
    waiter.join(timeout=60)
    assert not waiter.is_alive()
    assert result["ds"].root == done.root and len(calls) == 3  # loaded, not generated again
    assert result["ds"].manifest["created"] == done.manifest["created"]


def test_generate_in_spawned_workers_matches_in_process(tmp_path):
    a = generate_dataset("ordering", n=4, seed=1, env_kwargs={"length": 2}, workers=0, cache_dir=tmp_path / "a",
                         progress=False)
    b = generate_dataset("ordering", n=4, seed=1, env_kwargs={"length": 2}, workers=2, cache_dir=tmp_path / "b",
                         progress=False)
    assert torch.equal(a.observations, b.observations) and torch.equal(a.pairs, b.pairs)
    assert a.manifest["checksum"] == b.manifest["checksum"]


def test_append_trajectory_validates_and_keeps_the_format(tmp_path):
    root = tmp_path / "ds"
    trajs = _write(root, m=3)
    set_trajectory_pairs(root, 1, [[0, 2]])
    rng = np.random.default_rng(1)
    obs = rng.integers(0, 5, size=(4, 7, 7, 3), dtype=np.uint8)
    with pytest.raises(DatasetError, match=r"trajectory 3, pair \(3, 1\): p > q"):
        append_trajectory(root, obs, [0, 1, 2, 3], [[3, 1]])
    with pytest.raises(DatasetError, match=r"trajectory 3, step 2: action 7 not in \[0, 7\)"):
        append_trajectory(root, obs, [0, 1, 7, 3])
    with pytest.raises(DatasetError, match=r"observations of shape \[4, 7, 7, 1\], expected \[4, 7, 7, 3\]"):
        append_trajectory(root, obs[..., :1], [0, 1, 2, 3])
    assert len(load_dataset(root)) == 3  # refused appends left nothing behind
    assert append_trajectory(root, obs, [0, 1, 2, 3], None, seed=-1, success=True) == 3
    assert append_trajectory(root, obs[:2], [5, 6], [[0, 1]], seed=42) == 4
    ds = load_dataset(root, verify=True)  # checksums of the rewritten files hold
    assert len(ds) == 5 and ds.manifest["num_steps"] == sum(t["length"] for t in trajs) + 6
    assert torch.equal(ds.episode(3)["observation"], torch.from_numpy(obs))
    assert ds.episode(4)["action"].tolist() == [5, 6] and int(ds.seeds[4]) == 42
    assert not bool(ds.annotated[3]) and ds.pairs_of(4).tolist() == [[0, 1]]
    assert ds.pairs_of(1).tolist() == [[0, 2]]  # the side file still applies
    assert torch.equal(ds.episode(0)["observation"], torch.from_numpy(trajs[0]["obs"]))
    assert sorted(p.name for p in root.glob("*.tmp")) == []
    assert len(list(root.glob("observations*.bin"))) == 1  # the old file is gone
