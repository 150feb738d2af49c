#!/usr/bin/env python3
"""Do ViZDoom's depth bytes scale with the frame's rows?

Renders the same 12 steps of deathmatch (seed 3, one button at a time) at
every 4:3 resolution the engine has, samples each frame at the pixel
centres of a 320x240 grid, and compares the bytes with the 320x240 run's:
per surface (labels 0 = walls, 1 = floors and ceilings) the median ratio
and a least-squares line byte_240 = slope * byte_rows + offset.

Run from the repository root with the project's venv:
    .venv/bin/python studies/depth_rows.py results/depth-rows.json
"""

import json
import os
import sys

import numpy as np
import vizdoom as vzd

STEPS = 12


def run(name):
    g = vzd.DoomGame()
    g.load_config(os.path.join(vzd.scenarios_path, "deathmatch.cfg"))
    g.set_window_visible(False)
    g.set_screen_resolution(getattr(vzd.ScreenResolution, name))
    g.set_depth_buffer_enabled(True)
    g.set_labels_buffer_enabled(True)
    g.set_seed(3)
    g.init()
    g.new_episode()
    n = g.get_available_buttons_size()
    frames = []
    for t in range(STEPS):
        s = g.get_state()
        frames.append((s.depth_buffer.copy(), s.labels_buffer.copy()))
        a = [0] * n
        a[t % n] = 1 if t > 5 else 0
        g.make_action(a, 4)
    g.close()
    return frames


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "results/depth-rows.json"
    ref = run("RES_320X240")
    report = {"command": "studies/depth_rows.py", "seed": 3, "steps": STEPS, "resolutions": {}}
    for name in sorted(n for n in dir(vzd.ScreenResolution) if n.startswith("RES_")):
        w, h = map(int, name[4:].split("X"))
        if abs(w / h - 4 / 3) > 0.01:
            continue
        other = run(name)
        ys = ((np.arange(240) + 0.5) * h / 240).astype(int)
        xs = ((np.arange(320) + 0.5) * w / 320).astype(int)
        fit = {}
        for label, top, surface in [(0, 120, "wall"), (1, 250, "flat")]:
            b_all, a_all = [], []
            for (a, la), (b, lb) in zip(ref, other):
                bb, lbb = b[ys][:, xs], lb[ys][:, xs]
                m = (la == label) & (lbb == label) & (a > 5) & (a < top) & (bb > 0) & (bb < 250)
                b_all.append(bb[m].astype(float))
                a_all.append(a[m].astype(float))
            x, y = np.concatenate(b_all), np.concatenate(a_all)
            slope, offset = np.linalg.lstsq(np.vstack([x, np.ones_like(x)]).T, y, rcond=None)[0]
            fit[surface] = {
                "median_ratio": round(float(np.median(x / y)), 4),
                "slope": round(float(slope), 4),
                "offset": round(float(offset), 3),
                "pixels": int(len(x)),
            }
        report["resolutions"][f"{w}x{h}"] = fit
        print(f"{w}x{h}", fit, flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
