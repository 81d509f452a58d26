# Continual World 20: CW10 twice (thesis chapter 2, Table "CW20").
table: cw20
chapter: lifelong
title: "Continual World 20 (thesis Table 2c: success, forward transfer, forgetting; 5 seeds there)"
axes:
  strategy: [finetune, multitask, ewc, packnet, dgr, cril, tdgr]
  generator: [diffusion, gan]
  benchmark: [cw20]
metrics: [average_success, forward_transfer, forgetting, "learned:1/2", "learned:2/2"]
reference: {strategy: tdgr, generator: diffusion}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:
  - {strategy: finetune, average_success: [14.2, 4.0], forward_transfer: [-0.5, 3.0], forgetting: [82.2, 5.6]}
  - {strategy: multitask, average_success: [97.0, 1.0]}
  - {strategy: ewc, average_success: [19.4, 5.3], forward_transfer: [-2.8, 4.1], forgetting: [75.2, 7.5]}
  - {strategy: packnet, average_success: [74.1, 4.1], forward_transfer: [-20.4, 3.4], forgetting: [-0.2, 0.9]}
  - {strategy: dgr, generator: gan, average_success: [19.0, 2.1], forward_transfer: [0.8, 2.3], forgetting: [78.6, 2.3]}
  - {strategy: cril, generator: gan, average_success: [26.7, 6.5], forward_transfer: [-0.6, 0.7], forgetting: [72.1, 6.2]}
  - {strategy: tdgr, generator: gan, average_success: [20.6, 6.1], forward_transfer: [0.7, 3.4], forgetting: [76.3, 5.3]}
  - {strategy: dgr, generator: diffusion, average_success: [74.1, 4.1], forward_transfer: [18.9, 2.9], forgetting: [23.3, 3.3]}
  - {strategy: cril, generator: diffusion, average_success: [50.8, 4.4], forward_transfer: [4.4, 4.9], forgetting: [46.1, 5.4]}
  - {strategy: tdgr, generator: diffusion, average_success: [83.9, 3.0], forward_transfer: [30.6, 4.5], forgetting: [14.6, 2.9]}
claims:  # the thesis' readings of its CW20 table, checked by the report (learned: s_i(i) over each pass)
  - {claim: "PackNet's second pass learns less than its first",
     above: [{strategy: packnet, metric: "learned:1/2"}, {strategy: packnet, metric: "learned:2/2"}]}
  - {claim: "t-DGR's second pass learns more than its first (forward transfer)",
     above: [{strategy: tdgr, metric: "learned:2/2"}, {strategy: tdgr, metric: "learned:1/2"}]}
  - {claim: "t-DGR above PackNet", above: [{strategy: tdgr}, {strategy: packnet}]}
  - {claim: "t-DGR above Finetune", above: [{strategy: tdgr}, {strategy: finetune}]}
  - {claim: "t-DGR's forward transfer above Finetune's", metric: forward_transfer,
     above: [{strategy: tdgr}, {strategy: finetune}]}
