# How much of every batch is replay: t-DGR against DGR on CW10 (thesis chapter 2, Table "Replay Ratio").
table: replay-ratio
chapter: lifelong
title: "Replay ratio on CW10 (thesis Table 2d: success of t-DGR and DGR at r = 0.5 ... 0.9)"
axes:
  strategy: [dgr, tdgr]
  benchmark: [cw10]
  replay_ratio: [0.5, 0.6, 0.7, 0.8, 0.9]
metrics: [average_success]
reference: {strategy: tdgr}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:
  - {strategy: tdgr, replay_ratio: 0.5, average_success: [63.2, 2.6]}
  - {strategy: dgr, replay_ratio: 0.5, average_success: [52.8, 2.9]}
  - {strategy: tdgr, replay_ratio: 0.6, average_success: [66.3, 4.4]}
  - {strategy: dgr, replay_ratio: 0.6, average_success: [56.9, 4.5]}
  - {strategy: tdgr, replay_ratio: 0.7, average_success: [70.8, 4.1]}
  - {strategy: dgr, replay_ratio: 0.7, average_success: [62.5, 3.6]}
  - {strategy: tdgr, replay_ratio: 0.8, average_success: [75.0, 6.9]}
  - {strategy: dgr, replay_ratio: 0.8, average_success: [69.2, 4.9]}
  - {strategy: tdgr, replay_ratio: 0.9, average_success: [81.9, 3.3]}
  - {strategy: dgr, replay_ratio: 0.9, average_success: [75.0, 5.8]}
claims:  # the thesis: t-DGR above DGR at every replay ratio, both rising with it
  - {claim: "t-DGR above DGR at r = 0.5", above: [{strategy: tdgr, replay_ratio: 0.5}, {strategy: dgr, replay_ratio: 0.5}]}
  - {claim: "t-DGR above DGR at r = 0.7", above: [{strategy: tdgr, replay_ratio: 0.7}, {strategy: dgr, replay_ratio: 0.7}]}
  - {claim: "t-DGR above DGR at r = 0.9", above: [{strategy: tdgr, replay_ratio: 0.9}, {strategy: dgr, replay_ratio: 0.9}]}
  - {claim: "t-DGR at r = 0.9 above r = 0.5", above: [{strategy: tdgr, replay_ratio: 0.9}, {strategy: tdgr, replay_ratio: 0.5}]}
