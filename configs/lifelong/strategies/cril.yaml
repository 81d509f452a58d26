# CRIL (Gao et al. 2021, the thesis' baseline, appendix A.1): a start-state generator (conditioned on the task only)
# and a dynamics model (s, a) -> s' trained on real and replayed transitions; replayed trajectories are rolled out
# from generated start states with the previous learner for L steps. Generator steps as t-DGR's (10^4 per task plus
# 5 x 10^4 warm-up); the dynamics model gets the same step budget at the learner's batch size and learning rate.
strategy_options:
  cril:
    replay_ratio: 0.9
    generator: diffusion
    replay_length: global
    max_timestep: 200
    quality_demos: 10
    generator_config:
      loss: l2
      normalise: task          # one mean/std per task (a state's scale within its task, not between tasks)
    dynamics:
      hidden: 512
      layers: 3
      steps_per_task: 10000
      warmup_steps: 50000
      batch_size: 32
      lr: 1.0e-4
