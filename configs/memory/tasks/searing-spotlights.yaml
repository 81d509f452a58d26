# Memory Gym Searing Spotlights (thesis appendix): the agent visible for the first 6 steps (the lights dim off over 6
# steps), a single coin unlocking the exit, other settings at Memory Gym's defaults, 40,000 expert trajectories;
# 120 epochs for both methods. The main result tunes one head (base.yaml: head 1 of layer 1).
# E recalls every previous token, actions included (the task's annotator setting, memory.data.tasks.TASKS: recall tokens).
# The split memory loss (thesis appendix, 4 heads): --set model.n_heads=4 --set tuner.heads=split
data:
  n: 40000
  env_kwargs: {light_dim_off_duration: 6, agent_visible: false, num_coins: [1], use_exit: true}
train:
  epochs_by_method: {attention-tuner: 120, vanilla: 120}
