#!/bin/bash
# refs.sh PID SEEDS...: after PID ends, the single-task CW10 small references of each seed (one thread)
if [ "$1" != 0 ]; then while kill -0 "$1" 2>/dev/null; do sleep 30; done; fi
shift
source /work/venv/bin/activate; cd /work/exp_ref
export LONGHORIZON_CACHE=/work/cache_lifelong MPLBACKEND=Agg
for n in "$@"; do
  echo "refs seed $n start $(date)"
  python -m lifelong.reference --benchmark cw10 --preset small --seed "$n" --run-root /work/runs_cw/reference --set trainer.threads=1
  echo "refs seed $n end rc=$? $(date)"
done
