# Memory Gym: Mortar Mayhem, Mystery Path, Searing Spotlights (thesis chapter 3, Table "benchmark").
table: memory-gym
chapter: memory
title: "Memory Gym (thesis Table 3.1: success rate, vanilla Transformer against AttentionTuner)"
axes:
  task: [mortar-mayhem, mystery-path, searing-spotlights]
  method: [vanilla, attention-tuner]
metrics: [success_final, success_selected]  # final weights (the thesis' protocol), and those chosen by held-out loss
reference: {method: vanilla}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:
  - {task: mortar-mayhem, method: vanilla, success: [20.8, 42.2]}
  - {task: mortar-mayhem, method: attention-tuner, success: [99.8, 0.4]}
  - {task: mystery-path, method: vanilla, success: [97.3, 0.7]}
  - {task: mystery-path, method: attention-tuner, success: [98.7, 0.4]}
  - {task: searing-spotlights, method: vanilla, success: [62.2, 5.5]}
  - {task: searing-spotlights, method: attention-tuner, success: [64.2, 3.4]}
claims:  # the thesis' readings of its Memory Gym rows (final weights), checked by the report
  - {claim: "AttentionTuner above vanilla on Mortar Mayhem", metric: success_final,
     above: [{task: mortar-mayhem, method: attention-tuner}, {task: mortar-mayhem, method: vanilla}]}
  - {claim: "Mystery Path: vanilla at 90% or more", metric: success_final,
     at_least: [{task: mystery-path, method: vanilla}, 90]}
  - {claim: "Mystery Path: AttentionTuner at 90% or more", metric: success_final,
     at_least: [{task: mystery-path, method: attention-tuner}, 90]}
  - {claim: "Searing Spotlights: AttentionTuner not below vanilla", metric: success_final,
     at_least: [{task: searing-spotlights, method: attention-tuner}, {task: searing-spotlights, method: vanilla}]}
