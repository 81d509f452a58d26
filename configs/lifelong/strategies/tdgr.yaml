# t-DGR (thesis chapter 2, Algorithm 1; appendix A.1/A.2): a diffusion generator conditioned on the trajectory
# timestep replays n = r|D|/(1-r) trajectories of length L (the longest seen so far) at every bucket start, each
# state labelled by the previous learner; r of every batch is replay. generator_config holds only what differs from
# lifelong.generative.GeneratorConfig's defaults, which are the thesis' (1000 diffusion steps, 10^4 steps per task
# plus 5 x 10^4 warm-up, ancestral sampling); the size presets shrink it in their strategy_overrides.tdgr.
strategy_options:
  tdgr:
    replay_ratio: 0.9          # --replay-ratio; the thesis' ablation runs 0.5..0.9
    generator: diffusion       # --generator diffusion | gan
    replay_length: global      # global: L = longest trajectory seen so far (thesis); per_task: the reference code
    max_timestep: 200          # the demonstrations' step limit (data.max_steps)
    quality_demos: 10          # held-out expert demonstrations per task for the replay-quality curve
    priority: uniform          # uniform: the budget spread evenly (thesis) | drift: by the learner's drift per task
    priority_temperature: 1.0  # drift: softmax temperature (callbacks/replay/priority.py)
    generator_config:
      window: 1                # thesis: single states s_j given j; the reference code used 16-frame windows
      loss: l2                 # thesis equation; l1 is the reference code's
      normalise: task          # one mean/std per task (a state's scale within its task, not between tasks)
