#!/usr/bin/env python3
"""Speed anchor: vopyd's Vulkan engine against ncnn's Vulkan backend, side by side.

Both run the same network (PyD-Net, VOPyD-Net or the ResNet50 variants, at
256x512 unless --size says otherwise, the same seeded
weights written by `vopyd init-weights`) on the same Vulkan device (lavapipe
on CI machines) and precision, in one run; the script prints both latencies
and the ratio ncnn / vopyd (> 1: vopyd is faster).

ncnn has no sparsity-invariant convolution, so for VOPyD-Net each one is
decomposed into ncnn layers (mask multiply, convolution, box-count
convolution, max(count, 1), divide, bias, ReLU, min(count, 1)); its first mask
is given as an input. ncnn is timed on ready tensors, vopyd on the whole frame
(u8 frame conversion, rasterising VO points, reading disparity and depth), so
the comparison is conservative for vopyd.

Needs `pip install ncnn numpy` and a built vopyd binary:
    python3 bench/ncnn_anchor.py --vopyd target/release/vopyd --variant vopydnet --precision fp16
"""

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np

ENC = [16, 32, 64, 96, 128, 192]
DEC = [96, 64, 32, 8]
SPARSE_K = [9, 5, 3, 3, 1]
SPARSE_C = [16, 16, 16, 16, 1]


def read_safetensors(path):
    with open(path, "rb") as f:
        data = f.read()
    n = struct.unpack("<Q", data[:8])[0]
    header = json.loads(data[8 : 8 + n])
    base = 8 + n
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        lo, hi = info["data_offsets"]
        dtype = {"F32": np.float32, "F16": np.float16}[info["dtype"]]
        out[name] = np.frombuffer(data[base + lo : base + hi], dtype=dtype).astype(np.float32).reshape(info["shape"])
    return out


class Graph:
    """Builds an ncnn param/bin pair; inserts Split layers where a blob has several consumers."""

    def __init__(self):
        self.layers = []  # (type, name, inputs, outputs, params, weight bytes)

    def add(self, kind, name, inputs, outputs, params="", weights=b""):
        self.layers.append([kind, name, list(inputs), list(outputs), params, weights])
        return outputs[0] if outputs else None

    def write(self, param_path, bin_path):
        consumers = {}
        for layer in self.layers:
            for b in layer[2]:
                consumers.setdefault(b, []).append(layer)
        final = []
        for layer in self.layers:
            final.append(layer)
            for out in layer[3]:
                users = consumers.get(out, [])
                if len(users) > 1:
                    names = [f"{out}_s{i}" for i in range(len(users))]
                    final.append(["Split", f"split_{out}", [out], names, "", b""])
                    for i, user in enumerate(users):
                        user[2] = [names[i] if b == out else b for b in user[2]]
        blobs = set()
        for layer in final:
            blobs.update(layer[2])
            blobs.update(layer[3])
        with open(param_path, "w") as f:
            f.write("7767517\n%d %d\n" % (len(final), len(blobs)))
            for kind, name, ins, outs, params, _ in final:
                f.write("%-16s %-24s %d %d %s %s %s\n" % (kind, name, len(ins), len(outs), " ".join(ins), " ".join(outs), params))
        with open(bin_path, "wb") as f:
            for layer in final:
                f.write(layer[5])


def conv_bytes(w, b=None):
    # ncnn: a 4-byte flag (0 = raw fp32) before the weights, the bias raw.
    out = struct.pack("<I", 0) + np.ascontiguousarray(w, np.float32).tobytes()
    if b is not None:
        out += np.ascontiguousarray(b, np.float32).tobytes()
    return out


def conv(g, name, x, w, b, stride=1, act=None, deconv=False):
    cout = w.shape[1] if deconv else w.shape[0]
    k = w.shape[2]
    if deconv:
        # PyTorch [in, out, kh, kw] -> ncnn [out, in, kh, kw]; ncnn scatters without flipping.
        w = w.transpose(1, 0, 2, 3)
    params = "0=%d 1=%d 3=%d 5=%d 6=%d" % (cout, k, stride, 0 if b is None else 1, w.size)
    if not deconv:
        params += " 4=%d" % (k // 2)
    if act == "relu":
        params += " 9=1"
    elif act == "leaky":
        params += " 9=2 -23310=1,2.000000e-01"
    return g.add("Deconvolution" if deconv else "Convolution", name, [x], [name], params, conv_bytes(w, b))


def sparse_autoencoder(g, weights, sh, sw):
    """The five sparsity-invariant convolutions on inputs sd and mask0 at sh x sw."""
    g.add("Input", "sd", [], ["sd"], "0=%d 1=%d 2=1" % (sw, sh))
    g.add("Input", "mask0", [], ["mask0"], "0=%d 1=%d 2=1" % (sw, sh))
    s, m = "sd", "mask0"
    for i, (k, c) in enumerate(zip(SPARSE_K, SPARSE_C)):
        p = "sparse.%d" % i
        xm = g.add("BinaryOp", p + ".xm", [s, m], [p + ".xm"], "0=2")
        num = conv(g, p + ".num", xm, weights[p + ".weight"], None)
        cnt = conv(g, p + ".cnt", m, np.ones((1, 1, k, k), np.float32), None)
        den = g.add("BinaryOp", p + ".den", [cnt], [p + ".den"], "0=4 1=1 2=1.0")
        y = g.add("BinaryOp", p + ".div", [num, den], [p + ".div"], "0=3")
        bias = weights[p + ".bias"]
        y = g.add("Bias", p + ".bias", [y], [p + ".b"], "0=%d" % bias.size, bias.astype(np.float32).tobytes())
        if i < 4:
            y = g.add("ReLU", p + ".relu", [y], [p + ".relu"])
            m = g.add("BinaryOp", p + ".mask", [cnt], [p + ".mask"], "0=5 1=1 2=1.0")
        s = y
    return s


def skip_module(g, weights, dd, d):
    """d + DD' (the residual skip module on DD), as the blob "disparity"."""
    r = conv(g, "skip.reduce", dd, weights["skip.reduce.weight"], weights["skip.reduce.bias"], 1, "relu")
    r = conv(g, "skip.conv", r, weights["skip.conv.weight"], weights["skip.conv.bias"], 1, "relu")
    e = conv(g, "skip.expand", r, weights["skip.expand.weight"], weights["skip.expand.bias"])
    sc = conv(g, "skip.shortcut", dd, weights["skip.shortcut.weight"], weights["skip.shortcut.bias"])
    hsum = g.add("BinaryOp", "skip.sum", [e, sc], ["skip.sum"], "0=0")
    hrelu = g.add("ReLU", "skip.relu", [hsum], ["skip.relu"])
    corr = conv(g, "skip.out", hrelu, weights["skip.out.weight"], weights["skip.out.bias"])
    g.add("BinaryOp", "disparity", [d, corr], ["disparity"], "0=0")


def build(weights, variant, h, w):
    if variant in ("monodepth", "vomonodepth"):
        return build_resnet(weights, variant, h, w)
    g = Graph()
    g.add("Input", "image", [], ["image"], "0=%d 1=%d 2=3" % (w, h))
    x = "image"
    if variant == "vopydnet":
        s = sparse_autoencoder(g, weights, h // 2, w // 2)
        dd = g.add("Interp", "dd", [s], ["dd"], "0=2 1=2.0 2=2.0 6=0")
        x = g.add("Concat", "input4", ["image", dd], ["input4"], "0=0")
    feats = []
    for k in range(1, 7):
        a = conv(g, "encoder.%d.a" % k, x, weights["encoder.%d.a.weight" % k], weights["encoder.%d.a.bias" % k], 2, "leaky")
        x = conv(g, "encoder.%d.b" % k, a, weights["encoder.%d.b.weight" % k], weights["encoder.%d.b.bias" % k], 1, "leaky")
        feats.append(x)
    up = None
    for k in range(6, 0, -1):
        x = feats[k - 1] if up is None else g.add("Concat", "u.%d" % k, [feats[k - 1], up], ["u.%d" % k], "0=0")
        for i in range(4):
            p = "decoder.%d.conv.%d" % (k, i)
            x = conv(g, p, x, weights[p + ".weight"], weights[p + ".bias"], 1, "leaky" if i < 3 else None)
        if k >= 2:
            p = "decoder.%d.up" % k
            up = conv(g, p, x, weights[p + ".weight"], weights[p + ".bias"], 2, "leaky", deconv=True)
    e1 = g.add("Crop", "e1.0", [x], ["e1.0"], "-23309=1,0 -23310=1,1 -23311=1,0")
    sig = g.add("Sigmoid", "sigmoid", [e1], ["sigmoid"])
    half = g.add("BinaryOp", "scale", [sig], ["scale"], "0=2 1=1 2=0.3")
    d = g.add("Interp", "disparity", [half], ["disparity" if variant == "pydnet" else "D"], "0=2 1=2.0 2=2.0 6=0")
    if variant == "vopydnet":
        skip_module(g, weights, dd, d)
    return g


RESNET_GROUPS = [(64, 3), (128, 4), (256, 6), (512, 3)]
RESNET_DEC = [512, 256, 128, 64, 32, 16]


def build_resnet(weights, variant, h, w):
    """Monodepth-ResNet50 (docs/model.md), and with VOPyD-Net's VO branch at full resolution."""
    g = Graph()
    g.add("Input", "image", [], ["image"], "0=%d 1=%d 2=3" % (w, h))
    x = "image"
    if variant == "vomonodepth":
        dd = sparse_autoencoder(g, weights, h, w)
        x = g.add("Concat", "input4", ["image", dd], ["input4"], "0=0")

    def conv_elu(name, x, stride=1, linear=False):
        y = conv(g, name, x, weights[name + ".weight"], weights[name + ".bias"], stride)
        return y if linear else g.add("ELU", name + ".elu", [y], [name + ".elu"], "0=1.0")

    conv1 = conv_elu("encoder.conv1", x, 2)
    # Zero padding takes part in the maximum (Monodepth's): pad first, pool without.
    padded = g.add("Padding", "pool1.pad", [conv1], ["pool1.pad"], "0=1 1=1 2=1 3=1 4=0 5=0.0")
    pool1 = g.add("Pooling", "encoder.pool1", [padded], ["encoder.pool1"], "0=0 1=3 2=2 3=0 5=1")
    x, groups = pool1, []
    for gi, (n, blocks) in enumerate(RESNET_GROUPS, 1):
        for b in range(blocks):
            stride = 2 if b == blocks - 1 else 1
            p = "encoder.group%d.%d" % (gi, b)
            a = conv_elu(p + ".a", x)
            bb = conv_elu(p + ".b", a, stride)
            c = conv_elu(p + ".c", bb, linear=True)
            proj = conv_elu(p + ".proj", x, stride, linear=True)
            total = g.add("BinaryOp", p + ".sum", [c, proj], [p + ".sum"], "0=0")
            x = g.add("ELU", p + ".elu", [total], [p + ".elu"], "0=1.0")
        groups.append(x)
    skips = [groups[2], groups[1], groups[0], pool1, conv1, None]
    x, disp_up = groups[3], None
    for i, n in enumerate(RESNET_DEC):
        level = 6 - i
        up = g.add("Interp", "decoder.upconv%d.up" % level, [x], ["decoder.upconv%d.up" % level], "0=1 1=2.0 2=2.0")
        parts = [conv_elu("decoder.upconv%d" % level, up)]
        parts += [b for b in (skips[i], disp_up) if b is not None]
        cat = g.add("Concat", "decoder.iconv%d.input" % level, parts, ["decoder.iconv%d.input" % level], "0=0")
        x = conv_elu("decoder.iconv%d" % level, cat)
        if level <= 4:
            p = "decoder.disp%d" % level
            logit = conv(g, p, x, weights[p + ".weight"], weights[p + ".bias"])
            sig = g.add("Sigmoid", p + ".sigmoid", [logit], [p + ".sigmoid"])
            d = g.add("BinaryOp", p + ".scale", [sig], [p + ".scale"], "0=2 1=1 2=0.3")
            if level > 1:
                disp_up = g.add("Interp", p + ".up", [d], [p + ".up"], "0=1 1=2.0 2=2.0")
    d = g.add("Crop", "disp1.0", [d], ["disparity" if variant == "monodepth" else "D"], "-23309=1,0 -23310=1,1 -23311=1,0")
    if variant == "vomonodepth":
        skip_module(g, weights, dd, d)
    return g


def time_ncnn(param, model, variant, precision, h, w, frames, warmup, sd):
    import ncnn

    net = ncnn.Net()
    net.opt.use_vulkan_compute = True
    fp16 = precision == "fp16"
    net.opt.use_fp16_packed = fp16
    net.opt.use_fp16_storage = fp16
    net.opt.use_fp16_arithmetic = fp16
    net.load_param(param)
    net.load_model(model)
    rng = np.random.default_rng(0)
    image = rng.random((3, h, w), dtype=np.float32)
    mask = (sd > 0).astype(np.float32)

    def once():
        ex = net.create_extractor()
        ex.input("image", ncnn.Mat(image))
        if variant in ("vopydnet", "vomonodepth"):
            ex.input("sd", ncnn.Mat(sd[None]))
            ex.input("mask0", ncnn.Mat(mask[None]))
        ret, out = ex.extract("disparity")
        assert ret == 0, "ncnn extract failed"
        return np.array(out)

    for _ in range(warmup):
        once()
    times = []
    for _ in range(frames):
        t = time.perf_counter()
        out = once()
        times.append((time.perf_counter() - t) * 1e3)
    assert out.shape[-2:] == (h, w), out.shape
    return float(np.median(times))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vopyd", default="target/release/vopyd", help="vopyd binary")
    ap.add_argument("--variant", choices=["pydnet", "vopydnet", "monodepth", "vomonodepth"], default="vopydnet")
    ap.add_argument("--size", default="256x512", help="HxW (the ResNet variants take minutes a frame on lavapipe)")
    ap.add_argument("--precision", choices=["fp32", "fp16"], default="fp16")
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    args = ap.parse_args()
    h, w = map(int, args.size.lower().split("x"))
    # VOPyD-Net rasterises SD at half resolution, VOMonodepth at full.
    sh, sw = (h, w) if args.variant == "vomonodepth" else (h // 2, w // 2)
    with tempfile.TemporaryDirectory() as tmp:
        wpath = os.path.join(tmp, "w.safetensors")
        subprocess.run([args.vopyd, "init-weights", "--variant", args.variant, "--seed", "0", "--out", wpath], check=True, stdout=subprocess.DEVNULL)
        weights = read_safetensors(wpath)
        param, model = os.path.join(tmp, "net.param"), os.path.join(tmp, "net.bin")
        build(weights, args.variant, h, w).write(param, model)
        # A sparse grid as dense as the sample's VO points (~1% of cells).
        rng = np.random.default_rng(1)
        sd = np.where(rng.random((sh, sw)) < 0.01, rng.uniform(0.01, 0.3, (sh, sw)), 0).astype(np.float32)
        ncnn_ms = time_ncnn(param, model, args.variant, args.precision, h, w, args.frames, args.warmup, sd)
        jpath = os.path.join(tmp, "bench.json")
        subprocess.run(
            [args.vopyd, "bench", "--backend", "gpu", "--precision", args.precision, "--weights", wpath,
             "--size", args.size, "--pp", "off", "--power", "off", "--frames", str(args.frames), "--warmup", str(args.warmup), "--json", jpath],
            check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        with open(jpath) as f:
            report = json.load(f)["configurations"][0]
    ours = report["latency_ms"]["p50"]
    print("%-9s %-5s on %s" % (args.variant, args.precision, report["device"]))
    print("  ncnn  %9.1f ms/frame (median of %d)" % (ncnn_ms, args.frames))
    print("  vopyd %9.1f ms/frame (p50 of %d)" % (ours, args.frames))
    print("  ratio ncnn/vopyd = %.2f (%s)" % (ncnn_ms / ours, "vopyd faster" if ours < ncnn_ms else "ncnn faster"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
