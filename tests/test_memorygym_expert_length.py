"""Searing Spotlights' expert stays near the thesis' episode lengths (30 on average, at most 75)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("memory_gym", reason="memory-gym is installed with `pip install --no-deps memory-gym==1.0.2`")

from envs.memorygym import expert_episode, rollout_expert

# Layouts where the expert that always evades was held off its target for a long time (156, 221, 132 and 68 steps,
# found over seeds 0-399): a spotlight on the coin or the exit, and more spawning while it waited.
HELD_OFF = (68, 103, 53, 141)
SETTINGS = {"frame_size": 42}


def test_held_off_layouts_end_within_the_thesis_longest():
    lengths = [len(expert_episode("searing-spotlights", seed=s, env_kwargs=SETTINGS)) for s in HELD_OFF]
    assert max(lengths) <= 75, lengths
    # The layouts still hold off an expert that never walks straight.
    patient = [len(rollout_expert("searing-spotlights", seed=s, env_kwargs=SETTINGS, patience=None)[0])
               for s in HELD_OFF]
    assert max(patient) > 150 and all(p > n for p, n in zip(patient, lengths)), (patient, lengths)


def test_episodes_that_reach_their_target_are_unchanged():
    for s in range(8):
        default, expert = rollout_expert("searing-spotlights", seed=s, env_kwargs=SETTINGS)
        patient, _ = rollout_expert("searing-spotlights", seed=s, env_kwargs=SETTINGS, patience=None)
        assert expert.straight_from is None and default.success
        np.testing.assert_array_equal(default.actions, patient.actions)
