#!/usr/bin/env bash
# The first real GPU: on whatever Vulkan GPU the machine has, runs the GPU
# parity tests, `vopyd devices`, the bench matrix and a per-layer profile,
# and writes JSON, logs and charts to one folder (docs/gpu.md, "On a real
# GPU"). It builds nothing and reaches no network: it needs the vopyd
# binary, the GPU test binary and the Vulkan loader, carried with the call.
#
# Prepare here (no device time):
#   cargo build --release --locked && cargo test --release --locked --test gpu --no-run
#   mkdir -p .dev && cp target/release/vopyd .dev/ && strip .dev/vopyd
#   cp "$(ls -t target/release/deps/gpu-* | grep -v '\.d$' | head -1)" .dev/gpu-tests
#   (cd .dev && apt-get download libvulkan1)          # the Vulkan loader
# Then one call of the device tool, carry [".dev"], timeout_s about 420:
#   OUT=$OUT bash bench/device-check.sh .dev
#
# FRAMES (default 200) frames per configuration; SIZES (default "256x512
# 192x640") the network sizes of the matrix.
set -uo pipefail
cd "$(dirname "$0")/.."
dev=${1:?usage: device-check.sh DIR (holding vopyd, gpu-tests and the libvulkan1 .deb)}
OUT=${OUT:-/tmp/device-check}
FRAMES=${FRAMES:-200}
SIZES=${SIZES:-256x512 192x640}
mkdir -p "$OUT"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime-$(id -u)}"
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
failed=0
# step NAME COMMAND...: runs one step, its output in $OUT/NAME.log, and goes
# on after a failure, so that one broken step does not cost the others.
step() {
    local name=$1
    shift
    local start=$SECONDS
    echo "::: $name"
    if "$@" > "$OUT/$name.log" 2>&1; then
        echo "::: $name: ok in $((SECONDS - start)) s"
    else
        echo "::: $name: FAILED ($?) in $((SECONDS - start)) s; see $name.log"
        tail -n 20 "$OUT/$name.log"
        failed=1
    fi
}

if ! ldconfig -p | grep -q libvulkan.so.1; then
    for deb in "$dev"/*.deb; do
        [ -f "$deb" ] && dpkg -x "$deb" / && echo "unpacked $(basename "$deb")"
    done
    ldconfig || true
fi
# NVIDIA's driver may ship its ICD manifest outside the loader's search path.
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ] &&
    ! ls /usr/share/vulkan/icd.d/*nvidia* > /dev/null 2>&1; then
    export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
fi

{ nvidia-smi -L 2>/dev/null; uname -a; } > "$OUT/machine.txt"
step devices "$dev/vopyd" devices
# Parity first: a number from a wrong engine is worth nothing. The ResNet
# parity tests that CI leaves out (--ignored) run too: a GPU makes them quick.
if [ -x "$dev/gpu-tests" ]; then
    step parity "$dev/gpu-tests" --include-ignored --test-threads 1
else
    echo "::: parity: skipped, no $dev/gpu-tests (see the header)"
    failed=1
fi
# The shipped models, and the ResNet50 variants on seeded weights (none ships
# trained; their speed does not depend on the weights' values).
for size in $SIZES; do
    step "bench-$size" "$dev/vopyd" bench --backend gpu --precision fp16,fp32 --variant all \
        --pp both --size "$size" --frames "$FRAMES" --json "$OUT/bench-$size.json" \
        --chart "$OUT/bench-$size.png"
    step "bench-resnet-$size" "$dev/vopyd" bench --backend gpu --precision fp16,fp32 --variant resnet \
        --seeded --pp both --size "$size" --frames "$FRAMES" --json "$OUT/bench-resnet-$size.json" \
        --chart "$OUT/bench-resnet-$size.png"
done
first_size=${SIZES%% *}
# The network's own layers, without edge refinement (on by default; timed
# on its own below).
step layers-vopydnet "$dev/vopyd" bench --backend gpu --precision fp16 --variant vopydnet \
    --pp off --size "$first_size" --frames 50 --layers --no-refine-edges --json "$OUT/layers-vopydnet.json"
step layers-vomonodepth "$dev/vopyd" bench --backend gpu --precision fp16 --variant vomonodepth \
    --seeded --pp off --size "$first_size" --frames 50 --layers --no-refine-edges \
    --json "$OUT/layers-vomonodepth.json"
# The reply at the sample frame's size with REP 118 marking, made on the
# device (kernels/camera_map.comp): its `post.camera` layer time against the
# network-size frame above (docs/ipc.md, "ROS-style output").
step layers-vopydnet-camera "$dev/vopyd" bench --backend gpu --precision fp16 --variant vopydnet \
    --pp off --size "$first_size" --frames 50 --layers --no-refine-edges --output-size camera --invalid nan \
    --json "$OUT/layers-vopydnet-camera.json"
# Edge refinement on the device (kernels/guided_median.comp), on by
# default since 2026-12-24 on an estimate (3-6 ms on a TX2): its
# `post.refine_edges` layer time against the layers-vopydnet run above
# (docs/training.md, "Edge refinement") is the measurement that estimate
# waits for.
step layers-vopydnet-refined "$dev/vopyd" bench --backend gpu --precision fp16 --variant vopydnet \
    --pp off --size "$first_size" --frames 50 --layers --refine-edges \
    --json "$OUT/layers-vopydnet-refined.json"
# What fp16 arithmetic buys on this device: the same fp16 plans multiplying
# in fp32 (docs/gpu.md, "Precision"), against the layers-* runs above.
step layers-vopydnet-fp32-products "$dev/vopyd" bench --backend gpu --precision fp16 \
    --variant vopydnet --pp off --size "$first_size" --frames 50 --layers --no-refine-edges --fp32-products \
    --json "$OUT/layers-vopydnet-fp32-products.json"
step layers-vomonodepth-fp32-products "$dev/vopyd" bench --backend gpu --precision fp16 \
    --variant vomonodepth --seeded --pp off --size "$first_size" --frames 50 --layers \
    --no-refine-edges --fp32-products --json "$OUT/layers-vomonodepth-fp32-products.json"
# The planner's family rule against each family forced, the layers-vomonodepth
# run above being the rule's (docs/gpu.md, "Which family runs a convolution"):
# `bench/conv_families.py --runs $OUT` reads them back here.
for family in direct winograd gemm; do
    step "layers-vomonodepth-$family" "$dev/vopyd" bench --backend gpu --precision fp16 \
        --variant vomonodepth --seeded --pp off --size "$first_size" --frames 20 --layers \
        --no-refine-edges --conv-family "$family" --json "$OUT/layers-vomonodepth-$family.json"
done
echo "device-check: $( [ $failed = 0 ] && echo ok || echo 'some steps FAILED' ); results in $OUT"
exit $failed
