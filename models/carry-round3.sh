#!/usr/bin/env bash
# Copies each round-3 run's last checkpoint into models/round3/RUN, to commit
# before a session ends: a session may start on a fresh machine whose /work/runs
# is gone, and models/train-round3.sh seeds its runs from these copies.
# It carries the weights (F32), config.json, state.json and losses.csv, and
# for a run with validation sets (`train --val`) its val.csv and the best
# checkpoint's F16 weights and best.json; not Adam's moments, which are twice
# the weights and which a resumed run rebuilds.
#
#   bash models/carry-round3.sh && git add models/round3 && git commit -m "..."
#   RUN_GLOB='*-r4*' CARRY=models/round4 bash models/carry-round3.sh   # round 4's runs
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-/work/runs}
CARRY=${CARRY:-models/round3}
# Round 3's runs by default: every run but round 4's.
RUN_GLOB=${RUN_GLOB:-*}
for run_dir in "$RUNS"/$RUN_GLOB/; do
    run=$(basename "$run_dir")
    [ -f "$run_dir/checkpoint/state.json" ] || continue
    [ "$CARRY" = models/round3 ] && [[ $run == *-r4* ]] && continue
    out=$CARRY/$run
    mkdir -p "$out/checkpoint"
    cp "$run_dir"/config.json "$run_dir"/losses.csv "$out/"
    cp "$run_dir"/checkpoint/state.json "$run_dir"/checkpoint/model.safetensors "$out/checkpoint/"
    [ -f "$run_dir/val.csv" ] && cp "$run_dir/val.csv" "$out/"
    if [ -f "$run_dir/best/best.json" ]; then
        mkdir -p "$out/best"
        cp "$run_dir"/best/best.json "$run_dir"/best/model.f16.safetensors "$out/best/"
    fi
    echo "$out: $(cat "$out/checkpoint/state.json")"
done
