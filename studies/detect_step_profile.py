#!/usr/bin/env python3
"""Where a training step of the default detector spends its time, in a PyTorch replica, and two layout variants timed against it in one process.

Usage: .venv/bin/python studies/detect_step_profile.py > step-profile.json

The replica is `crates/detect/src/model.rs`'s default network (width 1.5,
the context block, output stride 4, the quality head, four input planes)
computing as `slamdoom detect train` does on a CPU with native bf16:
channels-last bf16 convolutions with the f32 weights cast at use, batch
norm keeping f32 statistics, a batch of 16 160x120 crops. Its loss is a
stand-in (cross-entropy and L1 on the outputs), and PyTorch's AdamW
replaces the fused one of `crates/detect/src/adamw.rs` (~2 ms of
difference a step): the step's network part is what is measured.

Printed: the median step time; the profiler's share of each operator's
self time over 20 steps; and, timed in turns of 5 steps within one
process (the host's speed drifts between processes), the median ratio of
each variant's step time to the replica's:
  stacked_1x1: the three 1x1 output layers (heatmaps, boxes, quality) as
    one convolution of their stacked weights;
  c2_bn_nchw: the first layer's batch norm (24 channels, the most
    elements) in NCHW, converting there and back, since channels-last
    bf16 batch norm with a channel count that is no multiple of 16 runs
    ~3x slower than NCHW on its own.
"""

import json
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.profiler import ProfilerActivity, profile

torch.set_num_threads(2)
WIDTH = 1.5
BATCH, PLANES, H, W = 16, 4, 120, 160
CLASSES = 5


def ch(c):
    return int(round(c * WIDTH / 8)) * 8


class ConvBn(nn.Module):
    def __init__(self, i, o, stride=1, dilation=1, nchw_bn=False):
        super().__init__()
        self.conv = nn.Conv2d(i, o, 3, stride, dilation, dilation=dilation, bias=False)
        self.bn = nn.BatchNorm2d(o)
        self.nchw_bn = nchw_bn

    def forward(self, x):
        c = self.conv
        y = F.conv2d(x, c.weight.to(x.dtype), None, c.stride, c.padding, c.dilation)
        if self.nchw_bn:
            return F.relu(self.bn(y.contiguous())).contiguous(memory_format=torch.channels_last)
        return F.relu(self.bn(y))


def one(c, x):
    return F.conv2d(x, c.weight.to(x.dtype), c.bias.to(x.dtype))


class Net(nn.Module):
    def __init__(self, stacked_1x1=False, c2_bn_nchw=False):
        super().__init__()
        c2, c4, c8, c16, f8, f4 = ch(16), ch(32), ch(64), ch(128), ch(64), ch(48)
        self.stacked_1x1 = stacked_1x1
        self.c2 = ConvBn(PLANES, c2, 2, nchw_bn=c2_bn_nchw)
        self.c4a, self.c4b = ConvBn(c2, c4, 2), ConvBn(c4, c4)
        self.c8a, self.c8b = ConvBn(c4, c8, 2), ConvBn(c8, c8)
        self.c16a, self.c16b, self.ctx = ConvBn(c8, c16, 2), ConvBn(c16, c16), ConvBn(c16, c16, 1, 2)
        self.lat16, self.lat8, self.p8 = nn.Conv2d(c16, f8, 1), nn.Conv2d(c8, f8, 1), ConvBn(f8, f8)
        self.lat8p, self.lat4, self.p4 = nn.Conv2d(f8, f4, 1), nn.Conv2d(c4, f4, 1), ConvBn(f4, f4)
        self.head = ConvBn(f4, f4)
        self.hm, self.reg, self.q = nn.Conv2d(f4, CLASSES, 1), nn.Conv2d(f4, 4, 1), nn.Conv2d(f4, CLASSES, 1)

    def forward(self, x):
        x = (x / 255.0 - 0.5).to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
        c2 = self.c2(x)
        c4 = self.c4b(self.c4a(c2))
        c8 = self.c8b(self.c8a(c4))
        c16 = self.c16b(self.c16a(c8))
        c16 = c16 + self.ctx(c16)

        def up(t, like):
            return F.interpolate(t, size=like.shape[2:], mode="nearest")

        p8 = self.p8(up(one(self.lat16, c16), c8) + one(self.lat8, c8))
        p4 = self.p4(up(one(self.lat8p, p8), c4) + one(self.lat4, c4))
        h = self.head(p4)
        outs = (self.hm, self.reg, self.q)
        if self.stacked_1x1:
            w = torch.cat([c.weight for c in outs]).to(h.dtype)
            b = torch.cat([c.bias for c in outs]).to(h.dtype)
            return F.conv2d(h, w, b).float().split([CLASSES, 4, CLASSES], 1)
        return tuple(one(c, h).float() for c in outs)


def variant(**kw):
    torch.manual_seed(0)
    net = Net(**kw).to(memory_format=torch.channels_last)
    return net, torch.optim.AdamW(net.parameters(), lr=1e-3)


X = torch.randint(0, 255, (BATCH, PLANES, H, W)).float()
T = torch.rand(BATCH, CLASSES, H // 4, W // 4)


def step(net, opt):
    hm, reg, q = net(X)
    loss = F.binary_cross_entropy_with_logits(hm, T) + reg.abs().mean() + F.binary_cross_entropy_with_logits(q, T)
    opt.zero_grad()
    loss.backward()
    opt.step()


def main():
    variants = {
        "replica": variant(),
        "stacked_1x1": variant(stacked_1x1=True),
        "c2_bn_nchw": variant(c2_bn_nchw=True),
    }
    for net, opt in variants.values():
        for _ in range(5):
            step(net, opt)
    net, opt = variants["replica"]
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(20):
            step(net, opt)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    shares = sorted(((e.key, e.self_cpu_time_total / total) for e in events), key=lambda kv: -kv[1])
    times = {k: [] for k in variants}
    for _ in range(20):
        for k, (n, o) in variants.items():
            t0 = time.perf_counter()
            for _ in range(5):
                step(n, o)
            times[k].append((time.perf_counter() - t0) / 5 * 1e3)
    base = times["replica"]
    print(
        json.dumps(
            {
                "torch": torch.__version__,
                "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                "threads": torch.get_num_threads(),
                "step_ms_median": {k: round(statistics.median(v), 2) for k, v in times.items()},
                "ratio_to_replica_median": {
                    k: round(statistics.median(a / b for a, b in zip(v, base)), 3) for k, v in times.items()
                },
                "self_time_share": {k: round(v, 4) for k, v in shares[:15]},
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
