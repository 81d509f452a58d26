# Continual World 10: ten Meta-World tasks one after another (thesis chapter 2, Table "CW10").
table: cw10
chapter: lifelong
title: "Continual World 10 (thesis Table 2a: success, forward transfer, forgetting; 5 seeds there)"
axes:
  strategy: [finetune, multitask, ewc, packnet, dgr, cril, tdgr]
  generator: [diffusion, gan]
  benchmark: [cw10]
metrics: [average_success, forward_transfer, forgetting]
reference: {strategy: tdgr, generator: diffusion}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:  # percent: [mean, 90% interval]
  - {strategy: finetune, average_success: [16.4, 6.4], forward_transfer: [-3.0, 6.0], forgetting: [78.8, 7.6]}
  - {strategy: multitask, average_success: [97.0, 1.0]}
  - {strategy: ewc, average_success: [18.6, 5.3], forward_transfer: [-6.3, 5.7], forgetting: [74.1, 6.1]}
  - {strategy: packnet, average_success: [81.4, 3.7], forward_transfer: [-14.8, 7.8], forgetting: [-0.1, 1.2]}
  - {strategy: dgr, generator: gan, average_success: [21.2, 3.7], forward_transfer: [-2.6, 3.3], forgetting: [74.4, 4.7]}
  - {strategy: cril, generator: gan, average_success: [24.0, 4.4], forward_transfer: [0.3, 4.5], forgetting: [72.0, 5.4]}
  - {strategy: tdgr, generator: gan, average_success: [17.4, 4.4], forward_transfer: [0.1, 3.1], forgetting: [79.8, 4.2]}
  - {strategy: dgr, generator: diffusion, average_success: [75.0, 5.8], forward_transfer: [-4.3, 5.1], forgetting: [17.8, 4.1]}
  - {strategy: cril, generator: diffusion, average_success: [28.4, 10.6], forward_transfer: [-1.1, 2.8], forgetting: [68.6, 10.4]}
  - {strategy: tdgr, generator: diffusion, average_success: [81.9, 3.3], forward_transfer: [-0.3, 4.9], forgetting: [14.4, 2.5]}
claims:  # the thesis' readings of its CW10 table, checked by the report
  - {claim: "t-DGR above DGR", above: [{strategy: tdgr}, {strategy: dgr}]}
  - {claim: "DGR above CRIL", above: [{strategy: dgr}, {strategy: cril}]}
  - {claim: "t-DGR above Finetune", above: [{strategy: tdgr}, {strategy: finetune}]}
  - {claim: "Multitask above t-DGR (the joint-training upper bound)", above: [{strategy: multitask}, {strategy: tdgr}]}
  - {claim: "oEWC at Finetune's level (within 10 points)", near: [{strategy: ewc}, {strategy: finetune}], within: 10}
  - {claim: "PackNet forgets about nothing (within 5 points of 0)", metric: forgetting,
     near: [{strategy: packnet}, 0], within: 5}
  - {claim: "t-DGR with a GAN falls to Finetune's level (within 10 points)",
     near: [{strategy: tdgr, generator: gan}, {strategy: finetune}], within: 10}
  - {claim: "DGR with a GAN falls to Finetune's level (within 10 points)",
     near: [{strategy: dgr, generator: gan}, {strategy: finetune}], within: 10}
