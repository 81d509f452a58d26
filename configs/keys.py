"""The keys of the TensorDicts both chapters pass around, named in one place.

Lifelong learning (flat steps of demonstrations, replay buffers, learner and generator batches, ``[N]``):
``observation`` ``[N, obs_dim]`` (a generator's window: ``[N, W, obs_dim]``), ``action`` ``[N, act_dim]``,
``task_id`` ``[N]`` (the task's index in the stream; also the generator's task condition), ``timestep`` ``[N]``
(0-based step in its trajectory; a window's first frame), ``trajectory`` ``[N]``, ``length`` ``[N]`` (its
trajectory's length), ``attempt`` ``[N]`` (the expert attempt that produced it) and, for dynamics models,
``next_observation``.

Learning to use memory (padded batches of whole demonstrations, ``[B]``): ``observation`` ``[B, T, *obs]``,
``action`` ``[B, T]``, ``length``, ``annotated``, ``pairs`` ``[B, K_max, 2]`` (memory dependency pairs ``(p, q)``,
rows past ``pair_count`` are -1), ``pair_count``, ``index`` (the trajectory in its dataset) and ``recall_tokens``
(the task's pairs recall tokens, not only observations: :mod:`memory.tokens`).

These strings are also the column names of buffers and caches on disk, so they never change.
"""

OBS = "observation"
ACTION = "action"
NEXT_OBS = "next_observation"
TASK = "task_id"
TIMESTEP = "timestep"
TRAJECTORY = "trajectory"
LENGTH = "length"
ATTEMPT = "attempt"

ANNOTATED = "annotated"
PAIRS = "pairs"
PAIR_COUNT = "pair_count"
INDEX = "index"
RECALL_TOKENS = "recall_tokens"
