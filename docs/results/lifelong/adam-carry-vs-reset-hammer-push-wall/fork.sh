#!/usr/bin/env bash
# usage: fork.sh SRC DST KEY=VALUE...: when SRC's bucket 1 is done, copy it to DST as at the end of bucket 1,
# change config keys (train.* only), and resume DST from there (bucket 1 is identical for the same seed).
set -eu
src=$RUNS/$1; dst=$RUNS/$2; shift 2
while [ ! -f "$src/checkpoints/bucket-01.ckpt" ]; do sleep 20; done
sleep 5
mkdir -p "$dst"
cp -a "$src/config.yaml" "$src/logs" "$src/success_matrix.csv" "$src/timing.json" "$dst/"
mkdir -p "$dst/checkpoints"; cp -a "$src/checkpoints/bucket-01.ckpt" "$dst/checkpoints/"
cp -a "$src/checkpoints/bucket-01.ckpt" "$dst/checkpoints/last.ckpt"
mkdir -p "$dst/strategy_state"; cp -a "$src/strategy_state/." "$dst/strategy_state/"
find "$dst/strategy_state" -name "*bucket-02*" -prune -exec rm -rf {} +
for kv in "$@"; do
  key=${kv%%=*}; val=${kv#*=}; leaf=${key#train.}
  python3 - "$dst/config.yaml" "$leaf" "$val" <<'PY'
import sys, yaml
p, leaf, val = sys.argv[1:]
c = yaml.safe_load(open(p)); c["train"][leaf] = yaml.safe_load(val); yaml.safe_dump(c, open(p, "w"), sort_keys=False)
PY
done
echo "forked $src -> $dst at $(date)"; ls -R "$dst/strategy_state" | head
bash $RUNS/two.sh "$(basename "$dst")" 0
