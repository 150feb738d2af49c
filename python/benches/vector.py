"""Steps/s of slamdoom's native vector env against Gymnasium's AsyncVectorEnv
over the single env and against a plain ViZDoom loop, same work, one call.

    python python/benches/vector.py --envs 2,4 --steps 2000 --repeats 5 > results/python-vector-bench.json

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
import statistics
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


def bench_case(envs, steps, repeats, gym, slamdoom):
    """Every contender with `envs` games; the contenders alternate (the
    machine's speed drifts) and each figure is the median of its repeats."""
    out = {"envs": envs, "steps_per_env": steps, "repeats": repeats}
    plain = [bench_plain(envs, steps) for _ in range(repeats)]
    out["plain_vizdoom_sps"] = statistics.median(plain)
    out["plain_vizdoom_runs"] = plain
    for map in (None, "oracle"):
        tag = "fpv" if map is None else "oracle_map"
        native, asynced = [], []
        for _ in range(repeats):
            native.append(bench_vector(slamdoom.vector.make(num_envs=envs, map=map), steps))
            asynced.append(bench_vector(gym.vector.AsyncVectorEnv([make_single(map) for _ in range(envs)]), steps))
        out[f"native_{tag}_sps"] = statistics.median(native)
        out[f"async_{tag}_sps"] = statistics.median(asynced)
        out[f"native_over_async_{tag}"] = out[f"native_{tag}_sps"] / out[f"async_{tag}_sps"]
        out[f"native_{tag}_runs"] = native
        out[f"async_{tag}_runs"] = asynced
    out["native_fpv_over_plain_vizdoom"] = out["native_fpv_sps"] / out["plain_vizdoom_sps"]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", default="2,4", help="numbers of games, comma-separated")
    ap.add_argument("--steps", type=int, default=2000, help="steps per game")
    ap.add_argument("--repeats", type=int, default=5, help="runs of each contender, alternating")
    a = ap.parse_args()
    import gymnasium as gym

    import slamdoom

    cases = [bench_case(int(n), a.steps, a.repeats, gym, slamdoom) for n in a.envs.split(",")]
    out = {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(), "cases": cases}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
