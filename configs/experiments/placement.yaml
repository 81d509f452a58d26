# Where the memory loss goes: which layer, and one head or all heads of it (thesis chapter 3, Table "memory
# loss ablations"). The small preset's Transformer has two layers: layer 1 is the first, layer 2 the last.
table: placement
chapter: memory
title: "Memory loss placement (thesis Table A.8: first / last layer, one head / all heads)"
axes:
  task: [hallway]
  method: [attention-tuner]
  layers: [[0], [1]]
  heads: [one, all]
metrics: [success]
reference: {layers: [0], heads: one}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
thesis:  # "last layer" is layer 4 of 4 in the thesis, layer 2 of 2 at small
  - {task: hallway, layers: [0], heads: one, success: [99.9, 0.1]}
  - {task: hallway, layers: [0], heads: all, success: [99.9, 0.2]}
  - {task: hallway, layers: [1], heads: one, success: [99.12, 1.7]}
  - {task: hallway, layers: [1], heads: all, success: [89.4, 22.5]}
  - {task: mortar-mayhem, layers: [0], heads: one, success: [99.8, 0.4]}
  - {task: mortar-mayhem, layers: [0], heads: all, success: [100.0, 0.1]}
claims:  # the thesis: the memory loss on the first layer's head works best
  - {claim: "first layer, one head at least last layer, one head", at_least: [{layers: [0], heads: one}, {layers: [1], heads: one}]}
  - {claim: "first layer, one head at least last layer, all heads", at_least: [{layers: [0], heads: one}, {layers: [1], heads: all}]}
