#!/usr/bin/env bash
# The round-4 training schedule (docs/training.md, issue 28): both networks
# on world 2, the synthetic streets with textured cars, vans, trucks,
# cyclists, pedestrians, trees, poles and fences, at 256x512 from the
# shipped models, at equal budget. Idempotent: run it again
# after any stop and it resumes where it was. Nothing here replaces models/:
# that is done by hand, and only when the held-out sets say so
# (docs/training.md, "Shipping a model").
#
#   setsid nohup bash models/train-round4.sh >runs4.log 2>&1 &   # DATA=/work/data RUNS=/work/runs
#   DEVICE=libtorch ...      # PyTorch's CPU kernels (docs/training.md, "LibTorch")
#   STAGE=5 ...              # stage 5: stage 4 at 4x the rate (below)
#   tail -f $RUNS/*-r4*.log  # progress
#
# Before a session ends: `RUN_GLOB='*-r4*' CARRY=models/round4 bash models/carry-round3.sh`.
set -euo pipefail
cd "$(dirname "$0")/.."
# `nice` ranks processes only inside one scheduler autogroup, so a job
# started with setsid lowers its whole session.
if [ "$(ps -o sid= -p $$ | tr -d ' ')" = "$$" ] && [ -w /proc/self/autogroup ]; then
    echo 19 >/proc/self/autogroup
fi
DATA=${DATA:-/work/data}
RUNS=${RUNS:-/work/runs}
mkdir -p "$DATA" "$RUNS"
# A fresh machine has no RUNS: seed each run from the copy carried in models/round4/.
for carried in models/round4/*/; do
    [ -d "$carried" ] || continue
    run=$(basename "$carried")
    if [ -f "$carried/config.json" ] && [ ! -f "$RUNS/$run/config.json" ]; then
        echo "seeding $RUNS/$run from $carried"
        mkdir -p "$RUNS/$run/checkpoint"
        cp "$carried"/config.json "$carried"/losses.csv "$RUNS/$run/"
        [ -f "$carried/val.csv" ] && cp "$carried/val.csv" "$RUNS/$run/"
        [ -d "$carried/best" ] && cp -r "$carried/best" "$RUNS/$run/"
        cp "$carried"/checkpoint/* "$RUNS/$run/checkpoint/"
        cp "$carried"/checkpoint/model.safetensors "$RUNS/$run/model.safetensors"
    fi
done
DEVICE=${DEVICE:-cpu}
features=train
[ "$DEVICE" = libtorch ] && features=train-tch
# A copy of the binary, so that rebuilding the work tree does not touch a running job.
bin="$RUNS/vopyd-r4-$DEVICE"
if [ ! -x "$bin" ]; then
    cargo build --locked --features "$features"
    cp target/debug/vopyd "$bin"
fi

synth() { nice -n 10 "$bin" synth --world 2 --resume "$@"; }
# Training: 60 varied sequences and 40 streets on KITTI's rig, 30 frames
# each at 828x250 (3,000 frames, the mix that made round 3's model), linked
# as one data folder.
synth --out "$DATA/w2-varied" --sequences 60 --frames 30 --seed 101 --size 828x250 --samples 1 --variety
synth --out "$DATA/w2-street" --sequences 40 --frames 30 --seed 105 --size 828x250 --samples 1
mkdir -p "$DATA/w2-mix"
for i in $(seq 0 59); do
    ln -sfn "../w2-varied/$(printf seq_%04d "$i")" "$DATA/w2-mix/$(printf seq_%04d "$i")"
done
for i in $(seq 0 39); do
    ln -sfn "../w2-street/$(printf seq_%04d "$i")" "$DATA/w2-mix/$(printf seq_%04d $((60 + i)))"
done
# Held-out sets of world 2, shaped as round 3's: 3 is KITTI's rig at
# 621x188 (like held-out 1), 4 varied rigs at 1242x375 (like held-out 2);
# and validation sets like each, on their own seeds, which pick checkpoints.
synth --out "$DATA/test3" --sequences 5 --frames 20 --seed 1100 --size 621x188 --samples 2
synth --out "$DATA/test4" --sequences 8 --frames 4 --seed 2100 --size 1242x375 --samples 2 --variety
synth --out "$DATA/val3" --sequences 5 --frames 20 --seed 3100 --size 621x188 --samples 2
synth --out "$DATA/val4" --sequences 8 --frames 4 --seed 4100 --size 1242x375 --samples 2 --variety
# Round 3's held-out sets, in the world they were rendered in, still scored.
nice -n 10 "$bin" synth --world 1 --resume --out "$DATA/test" --sequences 5 --frames 20 --seed 1000 \
    --size 621x188 --samples 2
nice -n 10 "$bin" synth --world 1 --resume --out "$DATA/test2" --sequences 8 --frames 4 --seed 2000 \
    --size 1242x375 --samples 2 --variety

# train RUN [flags...]: start RUN, or resume it; a finished run returns at once.
train() {
    local run=$1
    shift
    if [ -f "$RUNS/$run/config.json" ] && [ ! -f "$RUNS/$run/checkpoint/state.json" ]; then
        rm -r "${RUNS:?}/$run"
    fi
    local threads=${THREADS:-1}
    if [ -f "$RUNS/$run/config.json" ]; then
        RAYON_NUM_THREADS=$threads OMP_NUM_THREADS=$threads nice -n 19 "$bin" train --resume "$RUNS/$run" --device "$DEVICE"
    else
        RAYON_NUM_THREADS=$threads OMP_NUM_THREADS=$threads nice -n 19 "$bin" train --out "$RUNS/$run" \
            --checkpoint-every 25 --device "$DEVICE" "$@"
    fi
}

evaluate() {
    local run=$1
    for set in test3 test4 test test2; do
        [ -f "$RUNS/$run/eval-$set.json" ] ||
            nice -n 19 "$bin" eval --data "$DATA/$set" --weights "$RUNS/$run/model.safetensors" \
                --points vo_mono --json "$RUNS/$run/eval-$set.json" > /dev/null
    done
}

# Stage 4: 256x512 on world 2's mix, vo_mono points, from the shipped
# models, one epoch (750 steps of batch 4) at round 3's late rate.
# EDGE_FLAGS are the loss options the short ablation kept
# (docs/results/2026-12-23-ablation-edges.md); both networks get the same,
# so that the paper's comparison stays at equal supervision and budget.
EDGE_FLAGS=${EDGE_FLAGS:---full-res-loss}
stage4() {
    local network=$1 init=$2
    # shellcheck disable=SC2086 # EDGE_FLAGS is a list of flags
    train "$network-r4" --data "$DATA/w2-mix" --variant "$network" --size 256x512 --epochs 1 \
        --max-steps 750 --batch 4 --lr 2.5e-5 --points vo_mono --init "$init" \
        --val "$DATA/val3" --val "$DATA/val4" $EDGE_FLAGS > "$RUNS/$network-r4.log" 2>&1
    evaluate "$network-r4"
}
# Stage 5 (STAGE=5): stage 4 again from the shipped models at 4x the rate
# (1e-4, the short ablation's), since stage 4's edge F1 did not move at
# 2.5e-5 (docs/results/2026-12-23-round4.md). Same data, budget, loss and
# validation, both networks alike; runs NETWORK-r4-lr1e4.
stage5() {
    local network=$1 init=$2
    # shellcheck disable=SC2086 # EDGE_FLAGS is a list of flags
    train "$network-r4-lr1e4" --data "$DATA/w2-mix" --variant "$network" --size 256x512 --epochs 1 \
        --max-steps 750 --batch 4 --lr 1e-4 --points vo_mono --init "$init" \
        --val "$DATA/val3" --val "$DATA/val4" $EDGE_FLAGS > "$RUNS/$network-r4-lr1e4.log" 2>&1
    evaluate "$network-r4-lr1e4"
}
stage=stage${STAGE:-4}
case $stage in
    stage4 | stage5) ;;
    *) echo "train-round4.sh: STAGE=${STAGE} is not a stage (4 or 5)" >&2; exit 2 ;;
esac
# A run holds its 3,000 frames at 256x512: 15 GB of RSS when they were kept
# in f32, about 8 GB since they are kept compact (f16 images, sparse SD).
# On a 24 GB machine shared with builds the two networks run one after the
# other (with THREADS=2), and side by side with PARALLEL=1 where there is room.
networks=("$@")
[ ${#networks[@]} -gt 0 ] || networks=(vopydnet pydnet)
for network in "${networks[@]}"; do
    case $network in
        vopydnet) init=models/vopydnet.safetensors ;;
        pydnet) init=models/pydnet-128x256.safetensors ;;
        *) echo "train-round4.sh: unknown network '$network' (pydnet or vopydnet)" >&2; exit 2 ;;
    esac
    if [ "${PARALLEL:-0}" = 1 ]; then
        "$stage" "$network" "$init" &
    else
        "$stage" "$network" "$init"
    fi
done
wait
echo "round 4 done: compare $RUNS/*-r4/eval-*.json with docs/training.md before shipping"
