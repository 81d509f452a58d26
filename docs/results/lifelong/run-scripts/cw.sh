#!/bin/bash
# cw.sh STRATEGY SEED [THREADS]: run or resume /work/runs_cw/STRATEGY-cw10-SEED from /work/exp_cw
s=$1; n=$2; t=${3:-1}; d=/work/runs_cw/$s-cw10-$n
source /work/venv/bin/activate
cd /work/exp_cw
export LONGHORIZON_CACHE=/work/cache_lifelong MPLBACKEND=Agg
if [ -f "$d/config.yaml" ]; then
  args=(--resume "$d" --set trainer.threads=$t)
else
  args=(--strategy "$s" --benchmark cw10 --preset small --seed "$n" --run-dir "$d" --set trainer.threads=$t)
fi
/usr/bin/time -v -o "$d.time.$(date +%s)" python -m lifelong.fit "${args[@]}" >> "$d.log" 2>&1
