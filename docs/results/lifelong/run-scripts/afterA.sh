#!/bin/bash
# afterA.sh PID: when that tdgr-cw10-2 cw.sh ends, record it, then the references of seeds 2 and 3, then tdgr seed 3
while kill -0 "$1" 2>/dev/null; do sleep 30; done
d=/work/runs_cw/tdgr-cw10-2
echo "end $d $(date)"
if [ -f "$d/metrics.json" ]; then cp "$d".time.* "$d"/ 2>/dev/null; bash /work/record.sh "$d" lifelong/tdgr-cw10-small-2; fi
bash /work/runs_cw/refs.sh 0 2 3
bash /work/runs_cw/lane.sh tdgr:3
