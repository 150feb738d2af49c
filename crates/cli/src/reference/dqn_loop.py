"""CleanRL-style PyTorch DQN loop (dqn_atari.py's structure) on a ViZDoom
scenario: the reference of `slamdoom bench train`. One game, epsilon-greedy
acting with a batch-1 forward each step, FPV 84x84 grey 4-frame stacks, a
uint8 replay memory (next state by index, as CleanRL's
optimize_memory_usage), one update per 4 steps at batch 32 after `warmup`
random steps (Nature Q-network, target network, Huber loss summed,
centered RMSProp). Prints one JSON object with the env steps/s from the
first update to the end.

usage: python dqn_loop.py SPEC_JSON
SPEC: {"config": path.cfg, "width": 320, "height": 240, "frame_skip": 4,
       "actions": [[0/1 per button], ...], "steps": N, "warmup": W,
       "threads": T, "seed": S, "capacity": C}
"""
import json
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import vizdoom as vzd


class QNet(nn.Module):
    def __init__(self, c, actions):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(c, 32, 8, 4), nn.ReLU(), nn.Conv2d(32, 64, 4, 2), nn.ReLU(),
            nn.Conv2d(64, 64, 3, 1), nn.ReLU(), nn.Flatten(),
            nn.Linear(64 * 7 * 7, 512), nn.ReLU(), nn.Linear(512, actions))

    def forward(self, x):
        return self.net(x.float() / 255.0)


def main():
    spec = json.loads(sys.argv[1])
    torch.set_num_threads(spec["threads"])
    torch.set_flush_denormal(True)
    torch.manual_seed(spec["seed"])
    rng = np.random.default_rng(spec["seed"])
    game = vzd.DoomGame()
    game.load_config(spec["config"])
    game.set_window_visible(False)
    game.set_screen_format(vzd.ScreenFormat.RGB24)
    res = getattr(vzd.ScreenResolution, "RES_%dX%d" % (spec["width"], spec["height"]))
    game.set_screen_resolution(res)
    game.set_seed(spec["seed"])
    game.init()
    actions = [list(map(bool, a)) for a in spec["actions"]]
    na, skip = len(actions), spec["frame_skip"]

    def frame():
        s = game.get_state()
        rgb = torch.from_numpy(s.screen_buffer).float()
        grey = (rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114)[None, None]
        return F.interpolate(grey, size=(84, 84), mode="area")[0, 0].round().to(torch.uint8).numpy()

    cap = spec["capacity"]
    obs_buf = np.zeros((cap, 4, 84, 84), dtype=np.uint8)
    act_buf = np.zeros(cap, dtype=np.int64)
    rew_buf = np.zeros(cap, dtype=np.float32)
    done_buf = np.zeros(cap, dtype=np.float32)
    online, target = QNet(4, na), QNet(4, na)
    target.load_state_dict(online.state_dict())
    opt = torch.optim.RMSprop(online.parameters(), lr=2.5e-4, alpha=0.95, eps=0.01, centered=True)

    game.new_episode()
    f = frame()
    stack = np.stack([f] * 4)
    health = game.get_game_variable(vzd.GameVariable.HEALTH)
    kills = game.get_game_variable(vzd.GameVariable.KILLCOUNT)
    steps, warmup, n = spec["steps"], spec["warmup"], 0
    t_learn = None
    for step in range(steps):
        eps = max(0.1, 1.0 - step / 1e6)
        if step < warmup or rng.random() < eps:
            a = int(rng.integers(na))
        else:
            with torch.no_grad():
                a = int(online(torch.from_numpy(stack[None])).argmax(1).item())
        game.make_action(actions[a], skip)
        done = game.is_episode_finished()
        h2 = game.get_game_variable(vzd.GameVariable.HEALTH)
        k2 = game.get_game_variable(vzd.GameVariable.KILLCOUNT)
        r = max(-100.0, min(100.0, h2 - health)) / 100.0 + float(k2 > kills)
        health, kills = h2, k2
        i = n % cap
        obs_buf[i], act_buf[i], rew_buf[i], done_buf[i] = stack, a, r, float(done)
        n += 1
        if done:
            game.new_episode()
            health = game.get_game_variable(vzd.GameVariable.HEALTH)
            kills = game.get_game_variable(vzd.GameVariable.KILLCOUNT)
            f = frame()
            stack = np.stack([f] * 4)
        else:
            stack = np.concatenate([stack[1:], frame()[None]])
        if step >= warmup and step % 4 == 0:
            if t_learn is None:
                t_learn = (time.perf_counter(), step)
            idx = rng.integers(0, min(n, cap) - 1, 32)
            s = torch.from_numpy(obs_buf[idx])
            ns = torch.from_numpy(obs_buf[(idx + 1) % cap])
            with torch.no_grad():
                y = torch.from_numpy(rew_buf[idx]) + 0.99 * target(ns).max(1).values * (
                    1.0 - torch.from_numpy(done_buf[idx]))
            q = online(s).gather(1, torch.from_numpy(act_buf[idx])[:, None]).squeeze(1)
            loss = F.huber_loss(q, y, reduction="none").sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
    game.close()
    t0, s0 = t_learn
    print(json.dumps({"sps": (steps - s0) / (time.perf_counter() - t0), "envs": 1, "torch": torch.__version__}))


if __name__ == "__main__":
    main()
