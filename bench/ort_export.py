#!/usr/bin/env python3
"""vopyd's CPU backend against onnxruntime on the network vopyd exports, in one run.

  1. `vopyd export-seeded` writes the calibrated seeded weights (the ones
     `vopyd bench` uses), the sample frame's network inputs and the CPU
     backend's disparity on them (with --pp, the post-processed one too);
  2. `vopyd export-onnx` writes those weights as an ONNX graph;
  3. onnxruntime (CPU execution provider, --threads intra-op threads) runs the
     graph on the same inputs: the max abs difference to the CPU backend is
     the parity check, and the run fails above --tolerance;
  4. onnxruntime and `vopyd bench --json` (RAYON_NUM_THREADS=--threads) are
     timed in alternating rounds of --frames frames; each round gives a
     median per runtime, and the script prints the median over the rounds
     of each and their ratio.

vopyd's time is the whole frame (converting and resizing the 1242x375 camera
frame, rasterising the VO points, the network, depth); onnxruntime's is the
network alone on ready tensors, so the ratio is conservative for vopyd. The
script also prints the ratio of the networks alone: vopyd's frame less what
is not the network (the mean frame of a `bench --layers` run less the sum of
its steps), measured in a run of its own after the timed rounds, because
timing every step runs PP's two passes one after the other where the timed
frames run them at once.

Needs: pip install onnxruntime numpy (bash .ci/setup puts both in .venv), and
a built vopyd (nice -n 5 cargo build --release).
Usage: .venv/bin/python3 bench/ort_export.py [--variant vopydnet|pydnet|monodepth|vomonodepth] [--pp]
       [--frames 30] [--rounds 2] [--threads N] [--size 256x512] [--json OUT]
"""
import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np
import onnxruntime as ort


def run(cmd, **kwargs):
    try:
        return subprocess.run(cmd, check=True, **kwargs)
    except FileNotFoundError:
        sys.exit(f"error: cannot run {cmd[0]}: build it with `nice -n 5 cargo build --release` "
                 "or pass --vopyd PATH")
    except subprocess.CalledProcessError as err:
        sys.exit(f"error: {' '.join(cmd)} failed with status {err.returncode}")


def cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def vopyd_bench(args, weights, jpath, env, layers=False):
    """One `vopyd bench --json` run of the exported weights; its configuration record."""
    run([args.vopyd, "bench", "--weights", weights, "--size", args.size,
         "--frames", str(args.frames), "--warmup", str(args.warmup), "--json", jpath,
         "--pp", "on" if args.pp else "off", "--power", "off"] + (["--layers"] if layers else []),
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with open(jpath) as f:
        return json.load(f)["configurations"][0]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variant", default="vopydnet", choices=["vopydnet", "pydnet", "monodepth", "vomonodepth"])
    ap.add_argument("--pp", action="store_true", help="flip post-processing (in the graph, and vopyd bench --pp)")
    ap.add_argument("--frames", type=int, default=30, help="timed frames per round and runtime")
    ap.add_argument("--warmup", type=int, default=3, help="untimed frames before each round")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds (ort, vopyd, ort, vopyd, ...)")
    ap.add_argument("--threads", type=int, default=os.cpu_count(), help="threads for both runtimes")
    ap.add_argument("--size", default="256x512")
    ap.add_argument("--tolerance", type=float, default=1e-4, help="max abs disparity difference allowed")
    ap.add_argument("--vopyd", default=os.environ.get("VOPYD", "target/release/vopyd"))
    ap.add_argument("--keep", help="keep the exported model and inputs in this folder")
    ap.add_argument("--json", help="write the result here")
    args = ap.parse_args()
    h, w = map(int, args.size.lower().split("x"))

    with tempfile.TemporaryDirectory() as scratch:
        tmp = args.keep or scratch
        os.makedirs(tmp, exist_ok=True)
        weights = os.path.join(tmp, f"{args.variant}.safetensors")
        model = os.path.join(tmp, f"{args.variant}{'_pp' if args.pp else ''}.onnx")
        common = ["--variant", args.variant, "--size", args.size]
        run([args.vopyd, "export-seeded", *common, "--out", weights, "--inputs", tmp]
            + (["--pp"] if args.pp else []))
        run([args.vopyd, "export-onnx", "--weights", weights, "--size", args.size, "--out", model]
            + (["--pp"] if args.pp else []))

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = args.threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        sess = ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])
        feeds = {"image": np.load(os.path.join(tmp, "image.npy"))[None]}
        if args.variant in ("vopydnet", "vomonodepth"):
            feeds["sparse"] = np.load(os.path.join(tmp, "sparse.npy"))[None, None]
        ours = np.load(os.path.join(tmp, "disparity_pp.npy" if args.pp else "disparity.npy"))
        theirs = sess.run(["disparity"], feeds)[0]
        if theirs.shape != (1, 1, h, w):
            sys.exit(f"error: onnxruntime returned shape {theirs.shape}, expected (1, 1, {h}, {w})")
        diff = np.abs(ours - theirs[0, 0])
        print(f"parity: max abs {diff.max():.2e}, mean abs {diff.mean():.2e} "
              f"(vopyd cpu disparity std {ours.std():.3f}, bound {args.tolerance:.0e})")
        if not diff.max() <= args.tolerance:
            sys.exit(f"error: onnxruntime and vopyd differ by {diff.max():.2e} > {args.tolerance:.0e}")

        ort_ms, ours_ms, other_ms = [], [], []
        jpath = os.path.join(tmp, "bench.json")
        env = dict(os.environ, RAYON_NUM_THREADS=str(args.threads))
        for _ in range(args.rounds):
            for _ in range(args.warmup):
                sess.run(None, feeds)
            times = []
            for _ in range(args.frames):
                t = time.perf_counter()
                sess.run(None, feeds)
                times.append((time.perf_counter() - t) * 1e3)
            ort_ms.append(float(np.median(times)))
            ours_ms.append(vopyd_bench(args, weights, jpath, env)["latency_ms"]["p50"])
        # What is not the network: preprocessing (resize, rasterise) and
        # depth, the mean frame less the steps of its last frame.
        for _ in range(args.rounds):
            record = vopyd_bench(args, weights, jpath, env, layers=True)
            steps = sum(ms for _, ms in record.get("layers_ms", []))
            other_ms.append(max(record["latency_ms"]["mean"] - steps, 0.0))

    ort_median = float(np.median(ort_ms))
    ours_median = float(np.median(ours_ms))
    pp = " with PP" if args.pp else ""
    print(f"{args.variant} {args.size}{pp}, {args.threads} threads on {cpu_name()}, "
          f"{args.rounds} rounds x {args.frames} frames:")
    rounds = lambda ms: ", ".join(f"{m:.1f}" for m in ms)
    print(f"  onnxruntime {ort.__version__} (network only): {ort_median:8.1f} ms   (rounds: {rounds(ort_ms)})")
    print(f"  vopyd cpu (whole frame)          : {ours_median:8.1f} ms   (rounds: {rounds(ours_ms)})")
    print(f"  ratio vopyd / onnxruntime        : {ours_median / ort_median:8.2f}")
    other = float(np.median(other_ms))
    network = max(ours_median - other, 0.0)
    share = network / ours_median
    print(f"  vopyd network (est.)             : {network:8.1f} ms   "
          f"({other:.1f} ms of a frame is preprocessing and depth)")
    print(f"  ratio of the networks alone      : {network / ort_median:8.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"variant": args.variant, "size": args.size, "pp": args.pp, "threads": args.threads,
                       "cpu": cpu_name(), "frames": args.frames, "rounds": args.rounds,
                       "onnxruntime": ort.__version__, "parity_max_abs": float(diff.max()),
                       "ort_ms_median": ort_median, "vopyd_ms_median": ours_median,
                       "ort_ms_rounds": ort_ms, "vopyd_ms_rounds": ours_ms,
                       "ratio": ours_median / ort_median, "network_share": share,
                       "other_ms": other, "network_ratio": network / ort_median}, f, indent=2)
            f.write("\n")


if __name__ == "__main__":
    sys.exit(main())
