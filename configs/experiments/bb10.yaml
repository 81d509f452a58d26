# Blurry Boundaries 10: CW10's tasks in buckets that mix neighbouring tasks (thesis chapter 2, Table "BB10").
table: bb10
chapter: lifelong
title: "Blurry Boundaries 10 (thesis Table 2b: success; 5 seeds there)"
axes:
  strategy: [finetune, multitask, ewc, packnet, dgr, cril, tdgr]
  generator: [diffusion, gan]
  benchmark: [bb10]
metrics: [average_success]
reference: {strategy: tdgr, generator: diffusion}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:
  - {strategy: finetune, average_success: [21.7, 2.6]}
  - {strategy: multitask, average_success: [97.0, 1.0]}
  - {strategy: ewc, average_success: [21.8, 1.7]}
  - {strategy: packnet, average_success: [26.9, 5.6]}
  - {strategy: dgr, generator: gan, average_success: [35.6, 4.3]}
  - {strategy: cril, generator: gan, average_success: [37.5, 4.7]}
  - {strategy: tdgr, generator: gan, average_success: [28.3, 3.9]}
  - {strategy: dgr, generator: diffusion, average_success: [75.3, 4.4]}
  - {strategy: cril, generator: diffusion, average_success: [53.5, 5.5]}
  - {strategy: tdgr, generator: diffusion, average_success: [81.7, 4.0]}
claims:  # the thesis' readings of its BB10 table, checked by the report
  - {claim: "t-DGR above DGR", above: [{strategy: tdgr}, {strategy: dgr}]}
  - {claim: "t-DGR above PackNet", above: [{strategy: tdgr}, {strategy: packnet}]}
  - {claim: "DGR above PackNet", above: [{strategy: dgr}, {strategy: packnet}]}
  - {claim: "t-DGR above Finetune", above: [{strategy: tdgr}, {strategy: finetune}]}
  - {claim: "DGR above Finetune", above: [{strategy: dgr}, {strategy: finetune}]}
  - {claim: "PackNet below its own CW10 result", above: [{strategy: packnet, table: cw10}, {strategy: packnet}]}
