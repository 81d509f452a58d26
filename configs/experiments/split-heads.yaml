# The memory loss on one head or split across four (thesis appendix, the split memory loss on Searing Spotlights,
# with 4 heads where every other experiment has 2). The thesis gives no number: its text says the split "did not
# yield a notable improvement".
table: split-heads
chapter: memory
title: "Searing Spotlights: the memory loss on one head or split across the heads of a 4-head model"
axes:
  task: [searing-spotlights]
  method: [attention-tuner]
  n_heads: {values: [4], set: model.n_heads, default: 2}
  heads: [one, split]
metrics: [success_final]
reference: {heads: one}
seeds: {smoke: [1], small: [1], paper: [1, 2, 3, 4, 5]}
claims:  # the thesis: the split is no notable improvement over one head
  - {claim: "one head not below the split", metric: success_final,
     at_least: [{heads: one}, {heads: split}]}
