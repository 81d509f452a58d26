# Every chapter-2 run of the tables at `small`, in the order to run them: `python -m experiments plan` skips what
# is recorded, so this is also what is left.
preset: small
steps:
  - {table: prioritised-replay, only: {benchmark: cw10}}
  - {table: bb10, only: {strategy: [finetune, packnet, dgr, tdgr], generator: diffusion}}
  - {table: cw20, seeds: [1], only: {strategy: [finetune, packnet, tdgr], generator: diffusion}}
  - {table: cw10, only: {generator: diffusion}}
  - {table: cw10, seeds: [1], only: {strategy: [dgr, tdgr], generator: gan}}
  - {table: replay-length}
  - {table: cw20, seeds: [2, 3], only: {strategy: [finetune, packnet, tdgr], generator: diffusion}}
  - {table: prioritised-replay, only: {benchmark: bb10}}
