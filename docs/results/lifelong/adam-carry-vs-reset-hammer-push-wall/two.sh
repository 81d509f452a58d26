#!/usr/bin/env bash
# usage: two.sh NAME SEED [--set ...]: t-DGR on hammer,push-wall (small preset), one thread, from /work/exp_cw
set -u
name=$1; seed=$2; shift 2
source /work/venv/bin/activate
export LONGHORIZON_CACHE=/work/cache_lifelong MPLBACKEND=Agg
cd /work/exp_cw
dir=/work/runs_cw/$name
if [ -f "$dir/config.yaml" ]; then
  python -m lifelong.fit --resume "$dir" --set trainer.threads=1 >> "$dir.log" 2>&1
else
  python -m lifelong.fit --strategy tdgr --tasks hammer,push-wall --preset small --seed "$seed" --run-dir "$dir" \
    --set trainer.threads=1 --set eval.episodes=100 "$@" > "$dir.log" 2>&1
fi
