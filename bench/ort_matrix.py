#!/usr/bin/env python3
"""Every configuration of the CPU-vs-onnxruntime goal in one run, as a Markdown table.

Runs bench/ort_export.py for each variant x PP x threads x size (default: PyD-Net
and VOPyD-Net, PP off and on, 1 and 2 threads, 256x512 and 128x256) and prints
one row per configuration: onnxruntime's median, vopyd's whole frame, the
ratio, and the ratio of the networks alone (without vopyd's preprocessing
and depth). Say what else ran on the machine when you quote it.

Usage: .venv/bin/python3 bench/ort_matrix.py [--variants pydnet,vopydnet] [--threads 1,2]
       [--sizes 256x512,128x256] [--frames 10] [--rounds 2] [--json OUT]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", default="pydnet,vopydnet")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--sizes", default="256x512,128x256")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", help="write every configuration's result here")
    args = ap.parse_args()
    script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "ort_export.py")
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes.split(","):
            for variant in args.variants.split(","):
                for pp in (False, True):
                    for threads in args.threads.split(","):
                        out = os.path.join(tmp, "r.json")
                        cmd = [sys.executable, script, "--variant", variant, "--size", size,
                               "--threads", threads, "--frames", str(args.frames),
                               "--rounds", str(args.rounds), "--json", out] + (["--pp"] if pp else [])
                        print(" ".join(cmd[1:]), file=sys.stderr, flush=True)
                        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
                        with open(out) as f:
                            results.append(json.load(f))
    print("| variant | size | PP | threads | onnxruntime ms | vopyd ms (frame) | ratio | ratio, networks alone |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in results:
        print(f"| {r['variant']} | {r['size']} | {'on' if r['pp'] else 'off'} | {r['threads']} | "
              f"{r['ort_ms_median']:.1f} | {r['vopyd_ms_median']:.1f} | {r['ratio']:.2f} | "
              f"{r['network_ratio']:.2f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
            f.write("\n")


if __name__ == "__main__":
    sys.exit(main())
