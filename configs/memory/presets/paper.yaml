# The thesis' sizes: the model, dataset sizes, epochs and 1,000 evaluation trials of base.yaml and tasks/*.yaml,
# unchanged. About 5 days for Hallway on this machine's CPU: meant for a GPU (--accelerator gpu).
eval:
  trials: 1000
