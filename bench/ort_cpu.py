#!/usr/bin/env python3
"""vopyd's CPU backend against onnxruntime on the same network, in one run.

Builds VOPyD-Net / PyD-Net as a standard ONNX graph (opset 17) straight from
a vopyd weights file, following docs/model.md, then:

  1. checks numerics: runs `vopyd infer` and onnxruntime on the same
     preprocessed inputs and reports the max abs disparity difference;
  2. times both side by side (same machine, same thread count, same run)
     and prints the ratio of medians.

Needs: pip install onnx onnxruntime numpy safetensors
Usage: bench/ort_cpu.py [--variant vopydnet|pydnet] [--frames 30] [--threads 2]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper
from safetensors.numpy import load_file

ENC = [16, 32, 64, 96, 128, 192]


class Graph:
    def __init__(self, weights):
        self.w = weights
        self.nodes, self.inits = [], []
        self.n = 0

    def name(self, base):
        self.n += 1
        return f"{base}_{self.n}"

    def const(self, array, base="c"):
        name = self.name(base)
        self.inits.append(numpy_helper.from_array(np.asarray(array, dtype=np.float32), name))
        return name

    def op(self, kind, inputs, **attrs):
        out = self.name(kind.lower())
        self.nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def conv(self, x, prefix, stride=1, bias=True):
        w = self.w[prefix + ".weight"]
        k = w.shape[2]
        ins = [x, self.const(w, prefix + ".w")]
        if bias:
            ins.append(self.const(self.w[prefix + ".bias"], prefix + ".b"))
        return self.op("Conv", ins, kernel_shape=[k, k], strides=[stride, stride], pads=[k // 2] * 4)

    def lrelu(self, x):
        return self.op("LeakyRelu", [x], alpha=0.2)

    def up2(self, x):
        scales = self.const([1.0, 1.0, 2.0, 2.0], "scales")
        return self.op("Resize", [x, "", scales], mode="linear", coordinate_transformation_mode="half_pixel")


def build(weights, variant, h, w):
    g = Graph(weights)
    image = helper.make_tensor_value_info("image", TensorProto.FLOAT, ["N", 3, h, w])
    inputs = [image]
    x = "image"
    if variant == "vopydnet":
        inputs.append(helper.make_tensor_value_info("sd", TensorProto.FLOAT, ["N", 1, h // 2, w // 2]))
        zero, one = g.const(0.0), g.const(1.0)
        mask = g.op("Cast", [g.op("Greater", ["sd", zero])], to=TensorProto.FLOAT)
        y = "sd"
        for i, k in enumerate([9, 5, 3, 3, 1]):
            prefix = f"sparse.{i}"
            num = g.conv(g.op("Mul", [y, mask]), prefix, bias=False)
            ones = g.const(np.ones((1, 1, k, k)), "ones")
            cnt = g.op("Conv", [mask, ones], kernel_shape=[k, k], pads=[k // 2] * 4)
            b = g.const(weights[prefix + ".bias"].reshape(1, -1, 1, 1), prefix + ".b")
            y = g.op("Add", [g.op("Div", [num, g.op("Max", [cnt, one])]), b])
            if i < 4:
                y = g.op("Relu", [y])
            mask = g.op("Min", [cnt, one])
        dd = g.up2(y)
        x = g.op("Concat", ["image", dd], axis=1)
    feats = []
    for k in range(1, 7):
        x = g.lrelu(g.conv(x, f"encoder.{k}.a", stride=2))
        x = g.lrelu(g.conv(x, f"encoder.{k}.b"))
        feats.append(x)
    up = None
    for k in range(6, 0, -1):
        u = feats[k - 1] if up is None else g.op("Concat", [feats[k - 1], up], axis=1)
        for i in range(4):
            u = g.conv(u, f"decoder.{k}.conv.{i}")
            if i < 3:
                u = g.lrelu(u)
        if k >= 2:
            wt = weights[f"decoder.{k}.up.weight"]
            up = g.lrelu(g.op("ConvTranspose", [u, g.const(wt), g.const(weights[f"decoder.{k}.up.bias"])],
                              kernel_shape=[2, 2], strides=[2, 2]))
        else:
            e1 = u
    ch0 = g.op("Slice", [e1, g.const_int([0]), g.const_int([1]), g.const_int([1])])
    d = g.up2(g.op("Mul", [g.op("Sigmoid", [ch0]), g.const(0.3)]))
    if variant == "vopydnet":
        r = g.op("Relu", [g.conv(dd, "skip.reduce")])
        c = g.op("Relu", [g.conv(r, "skip.conv")])
        s = g.op("Relu", [g.op("Add", [g.conv(c, "skip.expand"), g.conv(dd, "skip.shortcut")])])
        d = g.op("Add", [d, g.conv(s, "skip.out")])
    out = helper.make_tensor_value_info("disparity", TensorProto.FLOAT, ["N", 1, h, w])
    g.nodes.append(helper.make_node("Identity", [d], ["disparity"]))
    model = helper.make_model(helper.make_graph(g.nodes, "vopydnet", inputs, [out], g.inits),
                              opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    return model


def const_int(self, values):
    name = self.name("i")
    self.inits.append(numpy_helper.from_array(np.asarray(values, dtype=np.int64), name))
    return name


Graph.const_int = const_int


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variant", default="vopydnet", choices=["vopydnet", "pydnet"])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--size", default="256x512")
    ap.add_argument("--vopyd", default=os.environ.get("VOPYD", "target/release/vopyd"))
    args = ap.parse_args()
    h, w = map(int, args.size.split("x"))

    with tempfile.TemporaryDirectory() as tmp:
        wpath = os.path.join(tmp, "w.safetensors")
        # Calibrated seeded weights (activations O(1)), the same ones `vopyd bench` uses.
        subprocess.run([args.vopyd, "export-seeded", "--variant", args.variant, "--size", args.size,
                        "--out", wpath, "--inputs", tmp], check=True)
        weights = load_file(wpath)
        model = build(weights, args.variant, h, w)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = args.threads
        opts.inter_op_num_threads = 1
        sess = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])

        image = np.load(os.path.join(tmp, "image.npy"))[None]
        feeds = {"image": image}
        if args.variant == "vopydnet":
            feeds["sd"] = np.load(os.path.join(tmp, "sparse.npy"))[None, None]
        ours = np.load(os.path.join(tmp, "disparity.npy"))
        theirs = sess.run(None, feeds)[0][0, 0]
        diff = np.abs(ours - theirs)
        print(f"numerics: max abs {diff.max():.2e}, mean abs {diff.mean():.2e} "
              f"(disparity std {ours.std():.3f})")

        for _ in range(3):
            sess.run(None, feeds)
        times = []
        for _ in range(args.frames):
            t = time.perf_counter()
            sess.run(None, feeds)
            times.append((time.perf_counter() - t) * 1e3)
        ort_ms = float(np.median(times))

        jpath = os.path.join(tmp, "bench.json")
        subprocess.run([args.vopyd, "bench", "--variant", args.variant, "--pp", "off", "--power", "off", "--size", args.size,
                        "--frames", str(args.frames), "--json", jpath], check=True,
                       env=dict(os.environ, RAYON_NUM_THREADS=str(args.threads)), stdout=subprocess.DEVNULL)
        ours_ms = json.load(open(jpath))["configurations"][0]["latency_ms"]["p50"]
    print(f"{args.variant} {args.size}, {args.threads} threads, median of {args.frames} frames:")
    print(f"  onnxruntime {ort.__version__}: {ort_ms:8.1f} ms")
    print(f"  vopyd cpu           : {ours_ms:8.1f} ms   (ratio vopyd/ort = {ours_ms / ort_ms:.2f})")


if __name__ == "__main__":
    sys.exit(main())
