#!/usr/bin/env bash
# usage: upto2.sh NAME: wait until NAME's learner has finished bucket 2 (the bucket-2 generator training starts),
# stop the run and evaluate last.ckpt with row 2's seeds.
name=$1; d=/work/runs_cw/$name
until grep -q "bucket 2: training the generator" "$d.log" 2>/dev/null; do sleep 15; done
pkill -f "run-dir $d " ; pkill -f "resume $d "; sleep 3
cd /work/exp_cw && source /work/venv/bin/activate && export LONGHORIZON_CACHE=/work/cache_lifelong
python /work/runs_cw/evalckpt.py "$d" "$d/checkpoints/last.ckpt" 2 2>&1 | grep epoch >> /work/runs_cw/results.txt
