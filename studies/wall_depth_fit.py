#!/usr/bin/env python3
"""The wall and floor depth formulas, fitted against ground truth.

For each seed, plays 300 steps of deathmatch at 320x240 (god mode; turns
in place, with a forward walk every third 40 steps) and, at rows 80, 120
and 160 of every third column, takes wall pixels (label 0 over 9 rows,
one depth byte over them: a vertical wall) and casts the pixel's ray from
the engine's pose against the level's blocking lines. The nearest hit's
z-depth (along the view axis) is the truth. Pixels whose hit lies over
12 units from the formula's depth (an unlisted surface: a step's riser,
a door) are dropped. Fits z = slope * byte + offset by least squares and
prints the median residual per byte band for the old formula
(7.20 d + 5.0) and the fit.

Floors: the first frame of each seed's episode (the player stands, so
there is no view bob), rows below the horizon whose floor pixels (label
1, at least 20) hold one byte; a floor 41 units below the eye (the
player's own sector: rows of another sector's floor do not hold the
byte the row of the plane would and are few) is at z = 41 fy / (v - cy).
Fitted the same way against the old (469223 d + 716000) / 65536.

Run from the repository root with the project's venv:
    .venv/bin/python studies/wall_depth_fit.py results/wall-depth-fit.json 3 7 11
"""

import json
import os
import sys

import numpy as np
import vizdoom as vzd

FX, CX = 160.0, 159.5
FY, CY = 192.0, 119.5
OLD = (7.20, 5.0)
BANDS = [(1, 10), (10, 20), (20, 30), (30, 40), (40, 60), (60, 80), (80, 100), (100, 127)]


def game(seed):
    """A deathmatch game at 320x240 with depth and labels, not yet started."""
    g = vzd.DoomGame()
    g.load_config(os.path.join(vzd.scenarios_path, "deathmatch.cfg"))
    g.set_window_visible(False)
    g.set_screen_resolution(vzd.ScreenResolution.RES_320X240)
    g.set_depth_buffer_enabled(True)
    g.set_labels_buffer_enabled(True)
    g.set_seed(seed)
    return g


def samples(seed):
    g = game(seed)
    g.set_sectors_info_enabled(True)
    g.set_available_game_variables(
        [vzd.GameVariable.POSITION_X, vzd.GameVariable.POSITION_Y, vzd.GameVariable.ANGLE]
    )
    g.add_game_args("+sv_cheats 1")
    g.init()
    g.new_episode()
    g.send_game_command("god")
    buttons = [str(b) for b in g.get_available_buttons()]
    forward = buttons.index("Button.MOVE_FORWARD")
    turn = buttons.index("Button.TURN_RIGHT")
    segs = None
    bytes_, truth = [], []
    for t in range(300):
        s = g.get_state()
        if segs is None:
            segs = np.array(
                [(l.x1, l.y1, l.x2, l.y2) for sec in s.sectors for l in sec.lines if l.is_blocking], float
            )
        x, y, angle = s.game_variables
        a = np.radians(angle)
        fwd = np.array([np.cos(a), np.sin(a)])
        left = np.array([-np.sin(a), np.cos(a)])
        d, lab = s.depth_buffer, s.labels_buffer
        p, q, e = np.array([x, y]), segs[:, :2], segs[:, 2:] - segs[:, :2]
        for v in (80, 120, 160):
            for u in range(4, 316, 3):
                col, lc = d[v - 4 : v + 5, u], lab[v - 4 : v + 5, u]
                if (lc != 0).any() or col.min() != col.max():
                    continue
                b = int(col[0])
                if b == 0 or b >= 127:
                    continue
                r = fwd + (CX - u) / FX * left
                den = r[0] * e[:, 1] - r[1] * e[:, 0]
                with np.errstate(divide="ignore", invalid="ignore"):
                    tt = ((q[:, 0] - p[0]) * e[:, 1] - (q[:, 1] - p[1]) * e[:, 0]) / den
                    ss = ((q[:, 0] - p[0]) * r[1] - (q[:, 1] - p[1]) * r[0]) / den
                ok = (tt > 1) & (ss >= 0) & (ss <= 1) & np.isfinite(tt)
                if ok.any():
                    bytes_.append(b)
                    truth.append(tt[ok].min())
        act = [0] * len(buttons)
        act[forward if (t // 40) % 3 == 2 else turn] = 1
        g.make_action(act, 4)
    g.close()
    return np.array(bytes_, float), np.array(truth)


def floor_samples(seed):
    g = game(seed)
    g.init()
    g.new_episode()
    s = g.get_state()
    d, lab = s.depth_buffer, s.labels_buffer
    bytes_, truth = [], []
    for v in range(130, 240):
        m = lab[v] == 1
        if m.sum() < 20:
            continue
        b = float(np.median(d[v][m]))
        if (d[v][m] == b).mean() < 0.9:
            continue
        bytes_.append(b)
        truth.append(41.0 * FY / (v - CY))
    g.close()
    return bytes_, truth


def fit_floor(seeds):
    d, z = [], []
    for s in seeds:
        b, t = floor_samples(s)
        d += b
        z += t
    d, z = np.array(d), np.array(z)
    old = (d * 469223 + 716000) / 65536
    slope, offset = np.linalg.lstsq(np.vstack([d, np.ones_like(d)]).T, z, rcond=None)[0]
    new = slope * d + offset
    bands = []
    for lo, hi in [(0, 10), (10, 20), (20, 40), (40, 80)]:
        m = (d >= lo) & (d < hi)
        if m.sum():
            bands.append(
                {
                    "bytes": [lo, hi],
                    "rows": int(m.sum()),
                    "truth_minus_old_median": round(float(np.median(z[m] - old[m])), 3),
                    "truth_minus_fit_median": round(float(np.median(z[m] - new[m])), 3),
                }
            )
    return {
        "seeds": seeds,
        "rows": int(len(d)),
        "fit": {"slope": round(float(slope), 4), "offset": round(float(offset), 3)},
        "old": "(469223 d + 716000) / 65536 = 7.160 d + 10.925",
        "truth_over_old_median": round(float(np.median(z / old)), 4),
        "bands": bands,
    }


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "results/wall-depth-fit.json"
    seeds = [int(s) for s in sys.argv[2:]] or [3, 7, 11]
    parts = [samples(s) for s in seeds]
    d = np.concatenate([p[0] for p in parts])
    z = np.concatenate([p[1] for p in parts])
    old = OLD[0] * d + OLD[1]
    keep = np.abs(z - old) < 12
    d, z, old = d[keep], z[keep], old[keep]
    slope, offset = np.linalg.lstsq(np.vstack([d, np.ones_like(d)]).T, z, rcond=None)[0]
    new = slope * d + offset
    report = {
        "command": "studies/wall_depth_fit.py " + " ".join(map(str, seeds)),
        "seeds": seeds,
        "pixels": int(len(d)),
        "dropped_over_12_units": int((~keep).sum()),
        "fit": {"slope": round(float(slope), 4), "offset": round(float(offset), 3)},
        "old": {"slope": OLD[0], "offset": OLD[1]},
        "old_abs_residual_median": round(float(np.median(np.abs(z - old))), 3),
        "fit_abs_residual_median": round(float(np.median(np.abs(z - new))), 3),
        "bands": [],
    }
    for lo, hi in BANDS:
        m = (d >= lo) & (d < hi)
        if m.sum():
            report["bands"].append(
                {
                    "bytes": [lo, hi],
                    "pixels": int(m.sum()),
                    "truth_minus_old_median": round(float(np.median(z[m] - old[m])), 3),
                    "truth_minus_fit_median": round(float(np.median(z[m] - new[m])), 3),
                }
            )
    report["floor"] = fit_floor([3, 7, 11, 20])
    print(json.dumps(report, indent=1))
    with open(out, "w") as f:
        json.dump(report, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
