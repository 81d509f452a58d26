# DGR (the thesis' baseline, appendix A.1): the same replay budget as t-DGR (n*L states per bucket start), sampled
# i.i.d. by a generator without timestep conditioning, labelled by the previous learner; r of every batch is replay.
strategy_options:
  dgr:
    replay_ratio: 0.9
    generator: diffusion
    replay_length: global
    max_timestep: 200
    quality_demos: 10
    priority: uniform          # uniform: the budget spread evenly (thesis) | drift: by the learner's drift per task
    priority_temperature: 1.0  # drift: softmax temperature (callbacks/replay/priority.py)
    generator_config:
      window: 1
      loss: l2
      normalise: task          # one mean/std per task (a state's scale within its task, not between tasks)
