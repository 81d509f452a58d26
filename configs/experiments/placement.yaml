# Where the memory loss goes: which layer, and one head or all heads of it (thesis chapter 3, Table "memory
# loss ablations"): the first layer (tuner.layers [0]) or the last ([-1]: layer 2 of 2 at small, 4 of 4 at paper).
table: placement
chapter: memory
title: "Memory loss placement (thesis Table A.8: first / last layer, one head / all heads)"
axes:
  task: [hallway]
  method: [attention-tuner]
  layers: {labels: {first: [0], last: [-1]}, default: first}
  heads: [one, all]
metrics: [success]
reference: {layers: first, heads: one}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:
  - {task: hallway, layers: first, heads: one, success: [99.9, 0.1]}
  - {task: hallway, layers: first, heads: all, success: [99.9, 0.2]}
  - {task: hallway, layers: last, heads: one, success: [99.12, 1.7]}
  - {task: hallway, layers: last, heads: all, success: [89.4, 22.5]}
  - {task: mortar-mayhem, layers: first, heads: one, success: [99.8, 0.4]}
  - {task: mortar-mayhem, layers: first, heads: all, success: [100.0, 0.1]}
claims:  # the thesis: the memory loss on the first layer's head works best
  - {claim: "first layer, one head at least last layer, one head", at_least: [{layers: first, heads: one}, {layers: last, heads: one}]}
  - {claim: "first layer, one head at least last layer, all heads", at_least: [{layers: first, heads: one}, {layers: last, heads: all}]}
