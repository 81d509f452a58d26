# AttentionTuner with memory dependency pairs on only a fraction of the demonstrations (thesis chapter 3,
# Figure "annotations ablation" and Table "Missing Annotations Ablations").
table: annotation-fraction
chapter: memory
title: "Missing annotations (thesis Table A.10: success against the annotated fraction)"
axes:
  task: [hallway]
  method: [attention-tuner]
  annotated_fraction: [0.1, 0.3, 1.0]
metrics: [success]
reference: {annotated_fraction: 1.0}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:  # the thesis measured 0%, 0.1%, 1%, 5%, 10%, 90%, 100%; 30% is not among them
  - {task: hallway, annotated_fraction: 0.1, success: [99.8, 0.5]}
  - {task: hallway, annotated_fraction: 1.0, success: [99.9, 0.1]}
  - {task: mortar-mayhem, annotated_fraction: 0.1, success: [100.0, 0.0]}
  - {task: mortar-mayhem, annotated_fraction: 1.0, success: [99.8, 0.4]}
claims:  # the thesis: a small annotated fraction already helps, nearly as much as every annotation
  - {claim: "10% annotated above vanilla", above: [{annotated_fraction: 0.1}, {table: ltmb, task: hallway, method: vanilla}]}
  - {claim: "10% annotated near 100% (within 10 points)", near: [{annotated_fraction: 0.1}, {annotated_fraction: 1.0}], within: 10}
