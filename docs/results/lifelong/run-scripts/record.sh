#!/bin/bash
# record.sh RUN_DIR NAME: copy a run's small files (no checkpoints) to docs/results/NAME in /work/main
set -e
src=$1; dst=/work/main/docs/results/$2
mkdir -p "$dst"
tar -C "$src" --exclude checkpoints --exclude strategy_state --exclude tensorboard --exclude '*.ckpt' --exclude '*.pt' -cf - . | tar -C "$dst" -xf -
echo "recorded $src -> $dst"
