"""PyTorch reference for `slamdoom bench detector`: the detector network's
convolutions, as the Rust network recorded them in one forward pass
(shapes, strides, padding, dilation, groups, bias), run in PyTorch on the
same libtorch, channels-last as the Rust network runs them, with random
weights and inputs of the recorded shapes. The ReLUs, additions and
upsampling between them are left out: the reference is the arithmetic
the network cannot avoid, so the Rust pass taking longer measures its
overhead.

Reads one JSON object on stdin:
  {"threads": T, "train_threads": U, "iters": N, "bf16": false,
   "single": [spec, ...], "flip": [spec, ...], "train": [spec, ...]}
and prints one JSON object: median ms of the whole list of convolutions
for the single and flip (batch 2) inference passes at T threads, of a
training step over the "train" list at U threads (each convolution
without a bias followed by a training-mode batch norm as in the network,
one backward pass of the sum of every output, no gradient for the first
layer's input, which is the image), each inference layer's own median ms,
and the GMAC/s of a 1024x1024 matrix multiply at T and U threads (the
CPU's attainable rate for dense arithmetic on this libtorch).

usage: python detector_convs.py < specs.json
"""
import json
import sys
import time

import torch
import torch.nn.functional as F


def median(v):
    v = sorted(v)
    return v[len(v) // 2]


def prepare(spec, dtype, train, first):
    n, c, h, w = spec["input"]
    o, ig, kh, kw = spec["weight"]
    cl = torch.channels_last
    x = (torch.rand(n, c, h, w) * 255.0).to(dtype).contiguous(memory_format=cl)
    if train and not first:
        x.requires_grad_(True)
    wt = (torch.randn(o, ig, kh, kw) * 0.05).to(dtype).contiguous(memory_format=cl)
    wt.requires_grad_(train)
    b = torch.zeros(o, dtype=dtype, requires_grad=train) if spec["bias"] else None
    bn = None
    if train and not spec["bias"]:
        bn = (torch.ones(o, requires_grad=True), torch.zeros(o, requires_grad=True))
    return x, wt, b, bn, spec


def conv(p):
    x, w, b, bn, s = p
    y = F.conv2d(x, w, b, s["stride"], s["padding"], s["dilation"], s["groups"])
    if bn is not None:
        y = F.batch_norm(y, None, None, bn[0], bn[1], training=True)
    return y


def timed(fn, iters, warm=3):
    v = []
    for i in range(iters + warm):
        t0 = time.perf_counter()
        fn()
        if i >= warm:
            v.append((time.perf_counter() - t0) * 1e3)
    return median(v)


def inference_ms(specs, dtype, iters):
    ps = [prepare(s, dtype, False, i == 0) for i, s in enumerate(specs)]

    def once():
        with torch.no_grad():
            for p in ps:
                conv(p)

    return timed(once, iters), ps


def training_ms(specs, dtype, iters):
    ps = [prepare(s, dtype, True, i == 0) for i, s in enumerate(specs)]

    def once():
        loss = sum(conv(p).float().sum() for p in ps)
        loss.backward()
        for p in ps:
            for t in (p[0], p[1], p[2]) + (p[3] or ()):
                if t is not None and t.grad is not None:
                    t.grad = None

    return timed(once, iters, warm=2)


def matmul_gmacs(threads, dtype):
    torch.set_num_threads(threads)
    n = 1024
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    ms = timed(lambda: a @ b, 10)
    return n**3 / (ms * 1e-3) / 1e9


def main():
    req = json.load(sys.stdin)
    torch.manual_seed(5)
    torch.set_flush_denormal(True)
    dtype = torch.bfloat16 if req.get("bf16") else torch.float32
    iters = req["iters"]
    out = {"cpu_capability": torch.backends.cpu.get_cpu_capability(), "torch": torch.__version__}
    torch.set_num_threads(req["threads"])
    out["single_ms"], ps = inference_ms(req["single"], dtype, iters)
    out["flip_ms"], _ = inference_ms(req["flip"], dtype, iters)
    layers = []
    for p in ps:
        with torch.no_grad():
            layers.append(timed(lambda: conv(p), iters))
    out["layer_ms"] = layers
    torch.set_num_threads(req["train_threads"])
    out["train_ms"] = training_ms(req["train"], dtype, max(iters // 3, 3))
    out["matmul_gmacs_per_s"] = {
        "threads": matmul_gmacs(req["threads"], dtype),
        "train_threads": matmul_gmacs(req["train_threads"], dtype),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
