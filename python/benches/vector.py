"""Steps/s of slamdoom's native vector env against Gymnasium's AsyncVectorEnv
over the single env and against a plain ViZDoom loop, same work, one call.

    python python/benches/vector.py --envs 2 --steps 2000 > results/python-vector-bench.json

The work per step: deathmatch at 320x240, frame skip 4, a random action
from the paper's 13, the frame made an 84x84 grey image. The plain loop is
ViZDoom's own Python API in one process per game (multiprocessing), doing
that resize in numpy; it draws no map. The map rows add the oracle map.
"""

import argparse
import json
import multiprocessing as mp
import os
import platform
import time

import numpy as np


def plain_vizdoom(steps, seed, out):
    import vizdoom as vzd

    g = vzd.DoomGame()
    g.load_config(os.path.join(os.path.dirname(vzd.__file__), "scenarios", "deathmatch.cfg"))
    g.set_window_visible(False)
    g.set_screen_resolution(vzd.ScreenResolution.RES_320X240)
    g.set_screen_format(vzd.ScreenFormat.RGB24)
    g.set_seed(seed)
    g.init()
    n = g.get_available_buttons_size()
    actions = [list(row) for row in np.eye(n, dtype=int)]
    rng = np.random.default_rng(seed)
    g.new_episode()
    rows = (np.arange(84) * 240) // 84
    cols = (np.arange(84) * 320) // 84
    t0 = time.perf_counter()
    for _ in range(steps):
        if g.is_episode_finished():
            g.new_episode()
        g.make_action(actions[rng.integers(n)], 4)
        s = g.get_state()
        if s is not None:
            grey = s.screen_buffer.mean(axis=2)
            _ = grey[rows][:, cols].astype(np.uint8)
    out.put(steps / (time.perf_counter() - t0))
    g.close()


def bench_plain(envs, steps):
    q = mp.Queue()
    ps = [mp.Process(target=plain_vizdoom, args=(steps, i + 1, q)) for i in range(envs)]
    for p in ps:
        p.start()
    rates = [q.get() for _ in ps]
    for p in ps:
        p.join()
    return sum(rates)


def bench_vector(envs, steps):
    rng = np.random.default_rng(0)
    envs.reset(seed=1)
    t0 = time.perf_counter()
    for _ in range(steps):
        envs.step(rng.integers(13, size=envs.num_envs))
    sps = steps * envs.num_envs / (time.perf_counter() - t0)
    envs.close()
    return sps


def make_single(map):
    def thunk():
        import slamdoom

        return slamdoom.DoomEnv(map=map)

    return thunk


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=2)
    ap.add_argument("--steps", type=int, default=2000, help="steps per game")
    a = ap.parse_args()
    import gymnasium as gym

    import slamdoom

    out = {"envs": a.envs, "steps_per_env": a.steps, "cpu": platform.processor() or platform.machine(),
           "cores": os.cpu_count()}
    out["plain_vizdoom_sps"] = bench_plain(a.envs, a.steps)
    for map in (None, "oracle"):
        tag = "fpv" if map is None else "oracle_map"
        out[f"native_{tag}_sps"] = bench_vector(slamdoom.vector.make(num_envs=a.envs, map=map), a.steps)
        asynced = gym.vector.AsyncVectorEnv([make_single(map) for _ in range(a.envs)])
        out[f"async_{tag}_sps"] = bench_vector(asynced, a.steps)
        out[f"native_over_async_{tag}"] = out[f"native_{tag}_sps"] / out[f"async_{tag}_sps"]
    out["native_fpv_over_plain_vizdoom"] = out["native_fpv_sps"] / out["plain_vizdoom_sps"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
