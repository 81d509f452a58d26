# The bounded cache's token score (memory/cache.py): the attention a token has received so far (max, the default)
# against its key scored by the tuned head's recall query (key), known when the token enters. Not a thesis table:
# its Future Work. The runs are the ltmb and memory-gym tables' own; memory.evaluate adds its rows to the
# bounded-cache table's cache_budget.json.
table: bounded-cache-key
chapter: memory
title: "Success with at most K cached tokens chosen by the tuned head: attention received so far against the key's recall score"
axes:
  task: [hallway, mortar-mayhem]
  method: [vanilla, attention-tuner]
metrics: ["cache:full", "cache:8/attention", "cache:8/attention/key", "cache:16/attention", "cache:16/attention/key",
          "cache:32/attention", "cache:32/attention/key", "cache:64/attention", "cache:64/attention/key"]
reference: {method: vanilla}
after: {module: memory.evaluate, args: [--tokens, "8,16,32,64", --policies, attention, --score, "max,key"]}
seeds: {smoke: [1], small: [1, 2, 3], paper: [1, 2, 3, 4, 5]}
beyond_thesis: true
claims:  # beyond the thesis: scored by the tuned head's recall query, a small budget keeps the full cache's success
  - {claim: "Hallway, AttentionTuner: K=8 by key near the full cache (within 5 points)",
     near: [{task: hallway, method: attention-tuner, metric: "cache:8/attention/key"}, {task: hallway, method: attention-tuner, metric: "cache:full"}], within: 5}
  - {claim: "Hallway, AttentionTuner: K=8 by key above K=8 by attention received",
     above: [{task: hallway, method: attention-tuner, metric: "cache:8/attention/key"}, {task: hallway, method: attention-tuner, metric: "cache:8/attention"}]}
  - {claim: "Mortar Mayhem, AttentionTuner: K=32 by key near the full cache (within 5 points)",
     near: [{task: mortar-mayhem, method: attention-tuner, metric: "cache:32/attention/key"}, {task: mortar-mayhem, method: attention-tuner, metric: "cache:full"}], within: 5}
  - {claim: "Mortar Mayhem, AttentionTuner: K=64 by key near the full cache (within 5 points)",
     near: [{task: mortar-mayhem, method: attention-tuner, metric: "cache:64/attention/key"}, {task: mortar-mayhem, method: attention-tuner, metric: "cache:full"}], within: 5}
  - {claim: "Mortar Mayhem, K=64 by key: AttentionTuner above vanilla",
     above: [{task: mortar-mayhem, method: attention-tuner, metric: "cache:64/attention/key"}, {task: mortar-mayhem, method: vanilla, metric: "cache:64/attention/key"}]}
