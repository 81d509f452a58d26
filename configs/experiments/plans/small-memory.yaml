# Every chapter-3 run of the tables at `small`, in the order to run them: `python -m experiments plan` skips what
# is recorded, so this is also what is left.
preset: small
steps:
  - {table: ltmb}
  - {table: memory-gym, seeds: 1, only: {task: [mystery-path, searing-spotlights]}}
  - {table: memory-gym, only: {task: mortar-mayhem}}
  - {table: bounded-cache}
  - {table: bounded-cache-window}
  - {table: annotation-fraction}
  - {table: annotation-noise}
  - {table: placement}
  - {table: split-heads}
  - {table: memory-gym, only: {task: [mystery-path, searing-spotlights]}}
