#!/usr/bin/env bash
# The loss options for sharper depth edges (docs/training.md, "Loss options")
# at a short, equal budget: 240 frames of world 2 (textured objects), 64x128,
# 2 epochs = 120 steps of batch 4 per row, vo_mono points, every row from the
# shipped VOPyD-Net. Then the shipped model itself and each row are scored on
# world 2's held-out sets (models/train-round4.sh renders them) with the
# boundary metric. Idempotent: run it again and it skips what is done.
#
#   bash models/ablation-edges.sh      # DATA=/work/data RUNS=/work/runs/ablation-edges
#   VOPYD=path/to/vopyd DEVICE=libtorch bash models/ablation-edges.sh
set -euo pipefail
cd "$(dirname "$0")/.."
# As a session leader (setsid), lower the whole session: `nice` ranks only within one.
if [ "$(ps -o sid= -p $$ | tr -d ' ')" = "$$" ] && [ -w /proc/self/autogroup ]; then
    echo 19 >/proc/self/autogroup
fi
DATA=${DATA:-/work/data}
R=${RUNS:-/work/runs/ablation-edges}
DEVICE=${DEVICE:-cpu}
if [ -z "${VOPYD:-}" ]; then
    cargo build --locked --features train
fi
B=${VOPYD:-target/debug/vopyd}
mkdir -p "$R"
nice -n 10 "$B" synth --out "$DATA/ablation-w2" --sequences 24 --frames 10 --seed 3 --world 2 \
    --size 414x125 --samples 1 --variety --resume
common=(--data "$DATA/ablation-w2" --variant vopydnet --size 64x128 --batch 4 --lr 1e-4
    --points vo_mono --init models/vopydnet.safetensors --checkpoint-every 20 --device "$DEVICE")
row() {
    local name=$1
    shift
    [ -f "$R/$name/done" ] && return
    rm -rf "${R:?}/$name"
    RAYON_NUM_THREADS=1 OMP_NUM_THREADS=1 nice -n 19 "$B" train --out "$R/$name" --epochs 2 \
        "${common[@]}" "$@" > "$R/$name.log" 2>&1
    touch "$R/$name/done"
}
# Two rows at a time, one thread each.
row self &
row full-res --full-res-loss &
wait
row smooth-half --smoothness 0.05 &
row gt --supervision gt &
wait
row both --supervision both &
row both-full-res --supervision both --full-res-loss &
wait
# The ground truth's gradient-matching term (round 4, after the rows above).
row gt-gradient --supervision gt --gt-gradient 1 &
row both-full-res-gradient --supervision both --full-res-loss --gt-gradient 1 &
wait
row gt-gradient4 --supervision gt --gt-gradient 4 &
row both-full-res-gradient4 --supervision both --full-res-loss --gt-gradient 4 &
wait
row gt-gradient16 --supervision gt --gt-gradient 16 &
row both-full-res-gradient16 --supervision both --full-res-loss --gt-gradient 16 &
wait
# The L1 penalty in place of berHu.
row gt-l1 --supervision gt --gt-loss l1 &
row both-full-res-l1 --supervision both --full-res-loss --gt-loss l1 &
wait
# L1 with the pixels near ground-truth edges (the metric's band) weighing 10.
row gt-l1-edge9 --supervision gt --gt-loss l1 --gt-edge-weight 9 &
row both-full-res-l1-edge9 --supervision both --full-res-loss --gt-loss l1 --gt-edge-weight 9 &
wait
# The same with the ground-truth term on the final map alone.
row gt-l1-edge9-final --supervision gt --gt-loss l1 --gt-edge-weight 9 --gt-scales final &
row both-full-res-l1-edge9-final --supervision both --full-res-loss --gt-loss l1 --gt-edge-weight 9 \
    --gt-scales final &
wait
score() {
    local name=$1 set=$2
    shift 2
    [ -f "$R/$name-$set.json" ] ||
        nice -n 10 "$B" eval --data "$DATA/$set" --points vo_mono --size 64x128 --json "$R/$name-$set.json" \
            "$@" > "$R/$name-$set.log" 2>&1
}
for set in test3 test4; do
    score shipped "$set" --weights models/vopydnet.safetensors
    score points "$set" --points-only linear
    # Every row trained above (each marks itself done).
    for done in "$R"/*/done; do
        name=$(basename "$(dirname "$done")")
        score "$name" "$set" --weights "$R/$name/model.safetensors"
    done
done
echo "ablation done: $R/*-test3.json and $R/*-test4.json"
