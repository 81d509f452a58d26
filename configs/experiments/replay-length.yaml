# Which timesteps t-DGR replays a past task at: 0..L-1 with L the longest trajectory seen so far (the thesis' text)
# or each task's own longest trajectory (the reference code). Not a thesis table; it decides the default.
table: replay-length
chapter: lifelong
title: "t-DGR replay length on CW10: global L (thesis text) against each task's own length (reference code)"
axes:
  strategy: [tdgr]
  benchmark: [cw10]
  replay_length: [global, per_task]
metrics: [average_success, forward_transfer, forgetting]
reference: {replay_length: global}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:
  - {strategy: tdgr, replay_length: global, average_success: [81.9, 3.3], forward_transfer: [-0.3, 4.9], forgetting: [14.4, 2.5]}
claims:  # the choice of the default: does each task's own length replay better than the global one?
  - {claim: "per_task above global", above: [{replay_length: per_task}, {replay_length: global}]}
  - {claim: "per_task at least global", at_least: [{replay_length: per_task}, {replay_length: global}]}
