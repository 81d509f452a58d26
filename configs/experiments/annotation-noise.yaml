# AttentionTuner with the recalled timestep p of every pair perturbed by rounded Gaussian noise of std sigma
# (thesis chapter 3, Table "Partially Imprecise Annotations Ablations").
table: annotation-noise
chapter: memory
title: "Imprecise annotations (thesis Table 3.2: success against the noise sigma on p)"
axes:
  task: [hallway]
  method: [attention-tuner]
  annotation_noise: [0.0, 2.0, 4.0]
metrics: [success]
reference: {annotation_noise: 0.0}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:  # the thesis measured sigma 0, 1, 2, 5, 10, 20; 4 is not among them
  - {task: hallway, annotation_noise: 0.0, success: [99.9, 0.1]}
  - {task: hallway, annotation_noise: 2.0, success: [82.0, 38.5]}
  - {task: mortar-mayhem, annotation_noise: 0.0, success: [99.8, 0.4]}
  - {task: mortar-mayhem, annotation_noise: 2.0, success: [99.7, 0.5]}
claims:  # the thesis: imprecise annotations degrade AttentionTuner gracefully
  - {claim: "sigma 2 still above vanilla", above: [{annotation_noise: 2.0}, {table: ltmb, task: hallway, method: vanilla}]}
  - {claim: "sigma 4 not below vanilla", at_least: [{annotation_noise: 4.0}, {table: ltmb, task: hallway, method: vanilla}]}
  - {claim: "sigma 0 at least sigma 4", at_least: [{annotation_noise: 0.0}, {annotation_noise: 4.0}]}
