# Replay that favours what the learner is losing (callbacks/replay/priority.py) against the thesis' even spread.
# Not a thesis table: its Future Work. The uniform rows are the t-DGR rows of cw10 and bb10 (the same runs).
table: prioritised-replay
chapter: lifelong
title: "t-DGR with the replay budget by the learner's drift per task against the thesis' even spread"
axes:
  strategy: [tdgr]
  benchmark: [cw10, bb10]
  priority: {values: [uniform, drift], set: "strategy_options.{strategy}.priority", default: uniform}
metrics: [average_success, forward_transfer, forgetting]
reference: {priority: uniform}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:
  - {strategy: tdgr, benchmark: cw10, priority: uniform, average_success: [81.9, 3.3], forward_transfer: [-0.3, 4.9], forgetting: [14.4, 2.5]}
  - {strategy: tdgr, benchmark: bb10, priority: uniform, average_success: [81.7, 4.0]}
beyond_thesis: true
claims:  # beyond the thesis: does the budget by drift help?
  - {claim: "CW10: drift above uniform", above: [{benchmark: cw10, priority: drift}, {benchmark: cw10, priority: uniform}]}
  - {claim: "CW10: drift forgets less than uniform", metric: forgetting,
     below: [{benchmark: cw10, priority: drift}, {benchmark: cw10, priority: uniform}]}
  - {claim: "BB10: drift above uniform", above: [{benchmark: bb10, priority: drift}, {benchmark: bb10, priority: uniform}]}
