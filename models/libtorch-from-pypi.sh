#!/usr/bin/env bash
# Makes a libtorch 2.9.0 folder for `--features train-tch` from PyPI's torch
# wheel, for machines that reach PyPI but not download.pytorch.org (whose CPU
# zip is the simpler route: unpack it and point LIBTORCH at it).
#
# PyPI's wheel is the CUDA build. Its libtorch_cpu.so needs only two small
# CUDA runtime libraries (cudart, cupti), which are installed beside it; its
# libtorch.so needs libtorch_cuda.so and the whole CUDA stack, so the folder
# gets an empty libtorch.so instead (vopyd uses no symbol of it).
#
#   bash models/libtorch-from-pypi.sh [DIR]        # default /work/libtorch
#   source DIR/env.sh                              # LIBTORCH, LD_LIBRARY_PATH
set -euo pipefail
dir=${1:-/work/libtorch}
venv=$dir/venv
python3 -m venv "$venv"
"$venv/bin/pip" install -q --no-deps torch==2.9.0 "nvidia-cuda-runtime-cu12==12.8.*" \
    "nvidia-cuda-cupti-cu12==12.8.*"
site=$("$venv/bin/python3" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
mkdir -p "$dir/lib"
ln -sfn "$site/torch/include" "$dir/include"
for lib in libc10.so libtorch_cpu.so libgomp.so.1 libshm.so; do
    ln -sf "$site/torch/lib/$lib" "$dir/lib/$lib"
done
echo "" | cc -shared -o "$dir/lib/libtorch.so" -x c -
printf 2.9.0 >"$dir/build-version"
cat >"$dir/env.sh" <<ENV
export LIBTORCH=$dir
export LD_LIBRARY_PATH=$dir/lib:$site/nvidia/cuda_runtime/lib:$site/nvidia/cuda_cupti/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}
ENV
echo "libtorch 2.9.0 in $dir; source $dir/env.sh, then cargo build --features train-tch"
