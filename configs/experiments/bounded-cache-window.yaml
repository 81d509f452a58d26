# The bounded cache's recent window (memory/cache.py): how many of the K places the attention policy keeps for the
# most recent tokens (the default, K // 2) and how many it leaves to the tuned head's choice (a 2-token window keeps
# only the last step and gives the head K - 2). Not a thesis table: its Future Work. The runs are the ltmb and
# memory-gym tables' own; memory.evaluate adds its rows to the bounded-cache table's cache_budget.json.
table: bounded-cache-window
chapter: memory
title: "Success with at most K cached tokens chosen by the tuned head: half the budget as a recent window against two tokens"
axes:
  task: [hallway, mortar-mayhem]
  method: [vanilla, attention-tuner]
metrics: ["cache:full", "cache:8/attention", "cache:8/attention/w2", "cache:16/attention", "cache:16/attention/w2"]
reference: {method: vanilla}
after: {module: memory.evaluate, args: [--tokens, "8,16", --policies, attention, --window, "2"]}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
beyond_thesis: true
claims:  # beyond the thesis: with more of the budget to the tuned head, K=8 keeps the full cache's success
  - {claim: "Hallway, AttentionTuner: K=8 with a 2-token window near the full cache (within 5 points)",
     near: [{task: hallway, method: attention-tuner, metric: "cache:8/attention/w2"}, {task: hallway, method: attention-tuner, metric: "cache:full"}], within: 5}
  - {claim: "Hallway, AttentionTuner: K=8 with a 2-token window above K=8 with a 4-token window",
     above: [{task: hallway, method: attention-tuner, metric: "cache:8/attention/w2"}, {task: hallway, method: attention-tuner, metric: "cache:8/attention"}]}
  - {claim: "Mortar Mayhem, AttentionTuner: K=8 with a 2-token window near the full cache (within 5 points)",
     near: [{task: mortar-mayhem, method: attention-tuner, metric: "cache:8/attention/w2"}, {task: mortar-mayhem, method: attention-tuner, metric: "cache:full"}], within: 5}
