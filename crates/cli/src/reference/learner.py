"""PyTorch reference for `slamdoom bench learner`: the same DQN update as
the Rust learner (Nature Q-network or dueling, batch of u8 states, target
network, Huber loss summed over the batch, centered RMSProp lr 2.5e-4,
alpha 0.95, eps 0.01) and batch-1 inference, timed the same way (median of
`iters` after 5 warm-up iterations). Prints one JSON object.

With a fourth argument `bf16` it also times PyTorch's own best CPU mixed
precision for the update: channels-last model and inputs under
`torch.autocast("cpu", torch.bfloat16)` (keys `train_ms_*_bf16`), the
reference for the Rust learner's `precision = "bf16"`.

usage: python learner.py THREADS IN_CHANNELS ITERS [bf16]
"""
import json
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class QNet(nn.Module):
    def __init__(self, c, actions, dueling):
        super().__init__()
        self.c1 = nn.Conv2d(c, 32, 8, 4)
        self.c2 = nn.Conv2d(32, 64, 4, 2)
        self.c3 = nn.Conv2d(64, 64, 3, 1)
        self.fc = nn.Linear(64 * 7 * 7, 512)
        self.out = nn.Linear(512, actions)
        self.dueling = dueling
        if dueling:
            self.v_fc = nn.Linear(64 * 7 * 7, 512)
            self.v_out = nn.Linear(512, 1)

    def forward(self, x):
        x = x.float() / 255.0
        h = F.relu(self.c1(x))
        h = F.relu(self.c2(h))
        h = F.relu(self.c3(h)).flatten(1)
        adv = self.out(F.relu(self.fc(h)))
        if not self.dueling:
            return adv
        v = self.v_out(F.relu(self.v_fc(h)))
        return v + adv - adv.mean(-1, keepdim=True)


def median(v):
    v = sorted(v)
    return v[len(v) // 2]


def main():
    threads, c, iters = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    torch.manual_seed(5)
    n, actions = 32, 13
    s = torch.randint(0, 256, (n, c, 84, 84), dtype=torch.uint8)
    ns = torch.randint(0, 256, (n, c, 84, 84), dtype=torch.uint8)
    a = (torch.arange(n) % actions).unsqueeze(1)
    ret = torch.full((n,), 0.5)
    disc = torch.full((n,), 0.99)

    def time_update(dueling, bf16=False):
        online, target = QNet(c, actions, dueling), QNet(c, actions, dueling)
        target.load_state_dict(online.state_dict())
        xs, xns = s, ns
        if bf16:
            online = online.to(memory_format=torch.channels_last)
            target = target.to(memory_format=torch.channels_last)
            xs = s.contiguous(memory_format=torch.channels_last)
            xns = ns.contiguous(memory_format=torch.channels_last)
        opt = torch.optim.RMSprop(online.parameters(), lr=2.5e-4, alpha=0.95, eps=0.01, centered=True)
        times = []
        for i in range(iters + 5):
            t0 = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                with torch.no_grad():
                    y = ret + disc * target(xns).float().max(1).values
                q = online(xs).float().gather(1, a).squeeze(1)
            loss = F.huber_loss(q, y, reduction="none").sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
            _ = loss.item()
            if i >= 5:
                times.append((time.perf_counter() - t0) * 1e3)
        return median(times)

    nature = time_update(False)
    dueling = time_update(True)
    net = QNet(c, actions, False)
    one = s[:1]
    times = []
    with torch.no_grad():
        for i in range(iters * 4 + 5):
            t0 = time.perf_counter()
            _ = net(one).argmax(1).tolist()
            if i >= 5:
                times.append((time.perf_counter() - t0) * 1e3)
    out = {"train_ms_nature": nature, "train_ms_dueling": dueling, "infer_ms": median(times),
           "torch": torch.__version__}
    if len(sys.argv) > 4 and sys.argv[4] == "bf16":
        out["train_ms_nature_bf16"] = time_update(False, True)
        out["train_ms_dueling_bf16"] = time_update(True, True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
