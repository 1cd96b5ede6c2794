#!/usr/bin/env bash
# `vopyd train --device wgpu|cuda|libtorch` end to end at a tiny size: builds
# vopyd with that backend, trains VOPyD-Net for two epochs of two steps on a rendered
# sequence on the GPU and, from the same start, on the CPU, then checks that
# - the first step's loss on the GPU equals the CPU's (same data, same
#   weights: the two backends compute one loss) within 1e-3 relative;
# - every loss is finite and the GPU run wrote a model that the CPU engine
#   runs (vopyd infer).
# Without a GPU, wgpu runs on lavapipe (mesa-vulkan-drivers), slowly.
# libtorch runs on the CPU and needs LIBTORCH and LD_LIBRARY_PATH (docs/training.md).
#
#   bash models/train-gpu-smoke.sh [wgpu|cuda|libtorch]   # default wgpu
#   PROFILE=dev bash models/train-gpu-smoke.sh libtorch    # reuse a debug build
set -euo pipefail
cd "$(dirname "$0")/.."
device=${1:-wgpu}
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime-$(id -u)}"
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
feature=train-$device
[ "$device" = libtorch ] && feature=train-tch
profile=${PROFILE:-release}
cargo build --locked --profile "$profile" --features "$feature"
dir=$profile
[ "$profile" = dev ] && dir=debug
bin=${CARGO_TARGET_DIR:-target}/$dir/vopyd
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$bin" synth --out "$work/data" --sequences 1 --frames 4 --size 256x96 --samples 1 --seed 9 >/dev/null
for on in cpu "$device"; do
    "$bin" train --device "$on" --data "$work/data" --variant vopydnet --size 64x128 \
        --epochs 2 --batch 2 --lr 1e-3 --out "$work/run-$on" 2>"$work/train-$on.log" ||
        { cat "$work/train-$on.log" >&2; exit 1; }
done
"$bin" infer --weights "$work/run-$device/model.safetensors" --backend cpu \
    --image "$work/data/seq_0000/image_02/data/0000000000.png" \
    --points "$work/data/seq_0000/vo_mono/0000000000.txt" \
    --intrinsics 200,200,128,48 --out-depth "$work/depth.npy" >/dev/null
python3 - "$work" "$device" <<'PY'
import csv, math, sys, pathlib
work, device = pathlib.Path(sys.argv[1]), sys.argv[2]
def losses(on):
    with open(work / f"run-{on}" / "losses.csv") as f:
        return [float(r["total"]) for r in csv.DictReader(f)]
cpu, gpu = losses("cpu"), losses(device)
assert len(gpu) == 4 and all(math.isfinite(v) for v in gpu), gpu
rel = abs(cpu[0] - gpu[0]) / abs(cpu[0])
assert rel < 1e-3, f"first-step loss: cpu {cpu[0]} vs {device} {gpu[0]} ({rel:.1e})"
print(f"{device} training: losses {', '.join(f'{v:.4f}' for v in gpu)}; first step {rel:.1e} off the CPU's")
PY
