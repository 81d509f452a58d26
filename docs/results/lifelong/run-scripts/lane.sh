#!/bin/bash
# lane.sh s:n [s:n ...] [THREADS env]: one after another; skips finished runs; records each finished one
for sn in "$@"; do
  s=${sn%%:*}; n=${sn##*:}; d=/work/runs_cw/$s-cw10-$n
  if [ -f "$d/metrics.json" ]; then echo "skip $d"; continue; fi
  echo "start $d $(date)"
  bash /work/runs_cw/cw.sh "$s" "$n" "${THREADS:-1}"
  echo "end $d rc=$? $(date)"
  if [ -f "$d/metrics.json" ]; then cp "$d".time.* "$d"/ 2>/dev/null; bash /work/record.sh "$d" "lifelong/$s-cw10-small-$n"; fi
done
