"""Datasets of demonstrations with memory dependency pairs: the format on disk, validation, ablations, generation.

A demonstration is a trajectory of observations and actions plus a set of memory dependency pairs ``(p, q)``,
``0 <= p <= q < T`` in 0-based timesteps: observation ``p`` is recalled to choose the action at ``q`` (thesis
chapter 3, "memory dependency pairs"). Conversion to token positions lives in :mod:`memory.tokens`, not here.

Format on disk (one folder, version 1)::

    DATASET/
      manifest.json        format, version, task, producer, env settings, obs shape/dtype, num_actions, counts,
                           generation settings, package versions, and for every array its file, dtype, shape, sha256
      observations.bin     [N, *obs_shape] obs_dtype   all steps of all trajectories, back to back (raw, row-major)
      actions.bin          [N] int64
      offsets.bin          [M] int64                   first step of trajectory i
      lengths.bin          [M] int64                   its number of steps T_i
      seeds.bin            [M] int64                   the env seed it was produced from (-1: unknown, e.g. human)
      success.bin          [M] bool
      annotated.bin        [M] bool                    whether trajectory i carries annotations (memory loss applies)
      pairs.bin            [K, 3] int64                rows (trajectory, p, q), sorted by trajectory
      annotations.json     optional side file of edits, merged on load (see below)

The raw ``.bin`` files map straight into :class:`tensordict.MemoryMappedTensor` (copy-on-write), so a 25 GB Memory
Gym dataset (84x84x3 frames) is read lazily, batch by batch. Steps are stored flat with offsets and
lengths, so trajectories of any length cost no padding on disk.

Editing pairs (the annotation tool) never rewrites the big files: :func:`set_trajectory_pairs` writes the new pairs of
one trajectory into ``annotations.json``, atomically (write a temporary file, ``fsync``, rename) and under an exclusive
lock (``filelock``) on ``annotations.lock``, so two writers cannot lose each other's edits and a crash leaves either the
old or the new file. The loader merges it: a trajectory listed there takes its pairs from the side file (``"pairs":
null`` marks it unannotated). :func:`compact_annotations` folds the side file into ``pairs.bin``, and
:func:`append_trajectory` adds a trajectory (a demonstration recorded by hand); both commit by rewriting the manifest.

Modules, one role each: :mod:`~memory.data.format` (names, validation, array files), :mod:`~memory.data.tasks`
(the task registry), :mod:`~memory.data.writer` (:class:`DatasetWriter`), :mod:`~memory.data.reader`
(:func:`load_dataset`, :class:`DemoDataset` and its padded batches), :mod:`~memory.data.annotations` (editing in
place, under the lock), :mod:`~memory.data.ablations` (the thesis' annotation ablations) and
:mod:`~memory.data.generation` (expert demonstrations in worker processes, cached).

Examples:
    >>> from memory.data.generation import generate_dataset  # doctest: +SKIP
    >>> ds = generate_dataset("hallway", n=100, seed=0, env_kwargs={"length": 5})  # doctest: +SKIP
    >>> batch = ds.collate([0, 1, 2])  # doctest: +SKIP
    >>> batch["observation"].shape  # [3, longest, 7, 7, 3]  # doctest: +SKIP
"""
