# Long-term Memory Benchmark: Hallway, Ordering, Counting in Minigrid (thesis chapter 3, Table "benchmark").
table: ltmb
chapter: memory
title: "LTMB (thesis Table 3.1: success rate, vanilla Transformer against AttentionTuner; p: thesis Table A.9)"
axes:
  task: [hallway, ordering, counting]
  method: [vanilla, attention-tuner]
metrics: [success]
reference: {method: vanilla}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:
  - {task: hallway, method: vanilla, success: [53.2, 28.3]}
  - {task: hallway, method: attention-tuner, success: [99.9, 0.1]}
  - {task: ordering, method: vanilla, success: [59.4, 22.9]}
  - {task: ordering, method: attention-tuner, success: [99.9, 0.3]}
  - {task: counting, method: vanilla, success: [6.0, 0.7]}
  - {task: counting, method: attention-tuner, success: [6.5, 0.4]}
claims:  # the thesis' readings of its LTMB rows, checked by the report
  - {claim: "AttentionTuner above vanilla on Hallway", above: [{task: hallway, method: attention-tuner}, {task: hallway, method: vanilla}]}
  - {claim: "AttentionTuner above vanilla on Ordering", above: [{task: ordering, method: attention-tuner}, {task: ordering, method: vanilla}]}
  - {claim: "Counting: both methods alike (within 5 points)", near: [{task: counting, method: attention-tuner}, {task: counting, method: vanilla}], within: 5}
