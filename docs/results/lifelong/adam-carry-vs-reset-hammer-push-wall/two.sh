#!/usr/bin/env bash
# usage: two.sh NAME SEED [--set ...]: t-DGR on hammer,push-wall (small preset), one thread, from $REPO
set -u
name=$1; seed=$2; shift 2
source $VENV/bin/activate
export LONGHORIZON_CACHE=$LONGHORIZON_CACHE_DIR MPLBACKEND=Agg
cd $REPO
dir=$RUNS/$name
if [ -f "$dir/config.yaml" ]; then
  python -m lifelong.fit --resume "$dir" --set trainer.threads=1 >> "$dir.log" 2>&1
else
  python -m lifelong.fit --strategy tdgr --tasks hammer,push-wall --preset small --seed "$seed" --run-dir "$dir" \
    --set trainer.threads=1 --set eval.episodes=100 "$@" > "$dir.log" 2>&1
fi
