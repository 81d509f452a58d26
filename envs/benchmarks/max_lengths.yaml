# Scripted-expert demonstrations per task (n=100, seed=0, max_steps=200,
# stopped at first success), written by `python -m envs.metaworld.demos --write-max-lengths`.
hammer-v3:
  successes: 100
  attempts: 100
  max_length: 77
  min_length: 59
  mean_length: 66.48
push-wall-v3:
  successes: 100
  attempts: 100
  max_length: 93
  min_length: 61
  mean_length: 78.89
faucet-close-v3:
  successes: 100
  attempts: 100
  max_length: 68
  min_length: 61
  mean_length: 64.73
push-back-v3:
  successes: 100
  attempts: 152
  max_length: 181
  min_length: 70
  mean_length: 87.06
stick-pull-v3:
  successes: 100
  attempts: 115
  max_length: 193
  min_length: 91
  mean_length: 119.61
handle-press-side-v3:
  successes: 100
  attempts: 100
  max_length: 53
  min_length: 28
  mean_length: 42.65
push-v3:
  successes: 100
  attempts: 100
  max_length: 74
  min_length: 49
  mean_length: 61.02
shelf-place-v3:
  successes: 100
  attempts: 105
  max_length: 133
  min_length: 67
  mean_length: 89.33
window-close-v3:
  successes: 100
  attempts: 100
  max_length: 88
  min_length: 76
  mean_length: 80.17
peg-unplug-side-v3:
  successes: 100
  attempts: 104
  max_length: 170
  min_length: 68
  mean_length: 108.0
