# The thesis' sizes: the model, dataset sizes, epochs and 1,000 evaluation trials of base.yaml and tasks/*.yaml,
# unchanged. Meant for a GPU (--accelerator gpu); about 5 days for Hallway on 2 CPU cores.
eval:
  trials: 1000
per_task:
  # Memory Gym: each env is a process of its own (pygame keeps one display per process), so waves stay small.
  mortar-mayhem: {eval: {wave: 16}}
  mystery-path: {eval: {wave: 16}}
  searing-spotlights: {eval: {wave: 16}}
