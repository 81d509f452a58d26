# Meta-World continual-learning benchmarks as data, loaded by envs/metaworld/benchmarks.py.
#
# Each entry names its unique tasks (Meta-World v3 ids; the order fixes the one-hot task id) and how the
# stream of buckets is built from them:
#   stream: sequential   one bucket per task in order, the whole task in it (hard boundaries); `repeat`
#                        passes over the list reuse the same tasks and the same one-hot ids.
#   stream: blurry       bucket i holds tasks i-1, i, i+1 (1-based; the ends hold two), and each task's
#                        demonstrations are split evenly by index over the buckets it appears in.
# Continual World: Wolczyk et al., "Continual World: A Robotic Benchmark For Continual Reinforcement
# Learning", NeurIPS 2021. BB10: Yue et al., "t-DGR", thesis chapter 2.

cw10:
  description: Continual World 10, one task per bucket.
  tasks: &cw10_tasks
    - hammer-v3
    - push-wall-v3
    - faucet-close-v3
    - push-back-v3
    - stick-pull-v3
    - handle-press-side-v3
    - push-v3
    - shelf-place-v3
    - window-close-v3
    - peg-unplug-side-v3
  stream: sequential
  repeat: 1

cw20:
  description: Continual World 20, CW10 twice (20 buckets, the same 10 tasks and one-hot ids).
  tasks: *cw10_tasks
  stream: sequential
  repeat: 2

bb10:
  description: Blurry Boundaries 10, CW10 tasks smeared over neighbouring buckets.
  tasks: *cw10_tasks
  stream: blurry
  repeat: 1
