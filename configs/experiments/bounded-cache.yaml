# A bounded key-value cache chosen by the tuned head (memory/cache.py) against recency: not a thesis table, its
# Future Work. The runs are the ltmb and memory-gym tables' own; memory.evaluate rolls each one out again under
# every budget and writes cache_budget.json beside its metrics.
table: bounded-cache
chapter: memory
title: "Success with at most K cached tokens: eviction by the tuned head's attention against recency"
axes:
  task: [hallway, mortar-mayhem]
  method: [vanilla, attention-tuner]
metrics: ["cache:full", "cache:8/attention", "cache:8/recency", "cache:16/attention", "cache:16/recency",
          "cache:32/attention", "cache:32/recency"]
reference: {method: vanilla}
after: {module: memory.evaluate, args: [--tokens, "8,16,32", --policies, "attention,recency"]}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
beyond_thesis: true
claims:  # beyond the thesis: the tuned head's choice keeps a small budget near the full cache where recency does not
  - {claim: "Hallway, AttentionTuner: K=8 by attention near the full cache (within 5 points)",
     near: [{task: hallway, method: attention-tuner, metric: "cache:8/attention"}, {task: hallway, method: attention-tuner, metric: "cache:full"}], within: 5}
  - {claim: "Hallway, AttentionTuner: K=8 by attention above K=8 by recency",
     above: [{task: hallway, method: attention-tuner, metric: "cache:8/attention"}, {task: hallway, method: attention-tuner, metric: "cache:8/recency"}]}
  - {claim: "Mortar Mayhem, AttentionTuner: K=8 by attention near the full cache (within 5 points)",
     near: [{task: mortar-mayhem, method: attention-tuner, metric: "cache:8/attention"}, {task: mortar-mayhem, method: attention-tuner, metric: "cache:full"}], within: 5}
  - {claim: "Mortar Mayhem, AttentionTuner: K=8 by attention above K=8 by recency",
     above: [{task: mortar-mayhem, method: attention-tuner, metric: "cache:8/attention"}, {task: mortar-mayhem, method: attention-tuner, metric: "cache:8/recency"}]}
