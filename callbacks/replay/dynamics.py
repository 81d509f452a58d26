"""CRIL's side model: training the dynamics model ``(s, a) -> s'`` on a bucket's real and replayed transitions.

The model itself is :class:`lifelong.generative.dynamics.DynamicsModel`, trained by
:func:`lifelong.generative.dynamics.train_dynamics`; this module prepares its data.
"""

from __future__ import annotations

from tensordict import TensorDict

from configs.keys import ACTION


def clipped_transitions(td: TensorDict) -> TensorDict:
    """``(observation, action, next_observation, task)`` of consecutive steps, actions clipped to [-1, 1].

    The environment clips every action it executes, and the learner labels replay with clipped actions, so the
    dynamics model learns the effect of the actions it will be rolled out with.
    """
    from lifelong.generative.dynamics import transitions

    out = transitions(td)
    out.set(ACTION, out[ACTION].clamp(-1.0, 1.0))
    return out
