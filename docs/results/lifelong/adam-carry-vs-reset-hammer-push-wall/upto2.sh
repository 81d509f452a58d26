#!/usr/bin/env bash
# usage: upto2.sh NAME: wait until NAME's learner has finished bucket 2 (the bucket-2 generator training starts),
# stop the run and evaluate last.ckpt with row 2's seeds.
name=$1; d=$RUNS/$name
until grep -q "bucket 2: training the generator" "$d.log" 2>/dev/null; do sleep 15; done
pkill -f "run-dir $d " ; pkill -f "resume $d "; sleep 3
cd $REPO && source $VENV/bin/activate && export LONGHORIZON_CACHE=$LONGHORIZON_CACHE_DIR
python $RUNS/evalckpt.py "$d" "$d/checkpoints/last.ckpt" 2 2>&1 | grep epoch >> $RUNS/results.txt
