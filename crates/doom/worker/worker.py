"""slamdoom engine worker: one ViZDoom game behind a compact binary protocol.

Started by the Rust `doom` crate as `python -c <this file> [--bench ...]`, one
process per game, in its own process group. It speaks over its stdin/stdout:

request  = u32 length (of what follows), u8 opcode, payload
reply    = u32 length (of what follows), u8 status (0 ok, 1 error), payload

Opcodes: 1 INIT (payload: JSON config), 2 RESET (payload: u64 seed),
3 STEP (payload: u32 action index), 4 CLOSE. INIT replies with a JSON
description of the game; RESET and STEP reply with an observation record whose
layout is documented in `crates/doom/src/protocol.rs` (the one reader of it).

The engine (a grandchild process) prints to stdout, so the protocol runs on a
duplicate of the original stdout descriptor and fd 1 is pointed at stderr.

No engine outlives its owner: on EOF of stdin, a broken pipe, any exception,
SIGTERM, or the parent going away (a watchdog polls getppid), the worker kills
its whole process group, engine included.
"""

import json
import os
import signal
import struct
import sys
import threading
import time

PROTO_OUT = os.dup(1)
os.dup2(2, 1)
PROTO_IN = 0

OP_INIT, OP_RESET, OP_STEP, OP_CLOSE = 1, 2, 3, 4

# Game variables always reported, in this order, before the scenario's own.
FIXED_VARS = [
    "KILLCOUNT",
    "HEALTH",
    "ARMOR",
    "SELECTED_WEAPON",
    "SELECTED_WEAPON_AMMO",
    "POSITION_X",
    "POSITION_Y",
    "POSITION_Z",
    "ANGLE",
    "DEAD",
]

FLAG_DONE, FLAG_DEAD, FLAG_STATE, FLAG_SECTORS = 1, 2, 4, 8

HEAD = struct.Struct("<BBHIddH")  # status, flags, reserved, tic, reward, total, nvars
LABEL = struct.Struct("<BIHHHHHfff")  # value, object id, name idx, x, y, w, h, pos xyz
OBJECT = struct.Struct("<IHffff")  # id, name idx, x, y, z, angle
SECTOR = struct.Struct("<ffH")  # floor, ceiling, nlines
LINE = struct.Struct("<ffffB")  # x1, y1, x2, y2, blocking


def kill_group(*_):
    """Kill this worker's process group (the engine with it), then exit."""
    try:
        os.killpg(os.getpgrp(), signal.SIGKILL)
    finally:
        os._exit(1)


def watchdog(parent):
    while True:
        time.sleep(0.25)
        if os.getppid() != parent:
            kill_group()


def read_exact(n):
    chunks = []
    while n > 0:
        b = os.read(PROTO_IN, n)
        if not b:
            raise EOFError("parent closed the pipe")
        chunks.append(b)
        n -= len(b)
    return b"".join(chunks)


def write_all(parts):
    total = sum(len(p) for p in parts)
    parts = [struct.pack("<I", total)] + parts
    while parts:
        n = os.writev(PROTO_OUT, parts)
        while parts and n >= len(parts[0]):
            n -= len(parts[0])
            parts.pop(0)
        if parts and n:
            parts[0] = memoryview(parts[0])[n:]


def flat(a):
    """A byte view of a numpy buffer (len() of a 2-D view counts rows)."""
    return memoryview(a).cast("B") if a.flags.c_contiguous else memoryview(a.copy()).cast("B")


def reply_error(msg):
    write_all([bytes([1]), msg.encode("utf-8", "replace")])


class Game:
    def __init__(self, cfg):
        import vizdoom as vzd

        self.vzd = vzd
        self.cfg = cfg
        g = vzd.DoomGame()
        path = cfg["scenario_path"]
        g.load_config(path)
        res = getattr(vzd.ScreenResolution, cfg["resolution"], None)
        if res is None:
            raise ValueError("unknown resolution " + cfg["resolution"])
        g.set_screen_resolution(res)
        g.set_screen_format(vzd.ScreenFormat.RGB24)
        g.set_window_visible(False)
        g.set_mode(vzd.Mode.PLAYER)
        g.set_depth_buffer_enabled(bool(cfg["depth"]))
        g.set_labels_buffer_enabled(bool(cfg["labels"]))
        g.set_objects_info_enabled(bool(cfg["objects"]))
        g.set_sectors_info_enabled(bool(cfg["sectors"]))
        g.set_audio_buffer_enabled(False)
        if cfg.get("episode_timeout"):
            g.set_episode_timeout(int(cfg["episode_timeout"]))
        self.scenario_buttons = [b.name for b in g.get_available_buttons()]
        self.scenario_vars = [v.name for v in g.get_available_game_variables()]
        buttons = cfg.get("buttons") or self.scenario_buttons
        g.set_available_buttons([getattr(vzd.Button, b) for b in buttons])
        extra = [v for v in self.scenario_vars if v not in FIXED_VARS]
        self.var_names = FIXED_VARS + extra
        g.set_available_game_variables([getattr(vzd.GameVariable, v) for v in self.var_names])
        self.god = bool(cfg.get("god"))
        if self.god:
            g.add_game_args("+sv_cheats 1")
        for a in cfg.get("game_args", []):
            g.add_game_args(a)
        g.init()
        self.g = g
        self.buttons = buttons
        self.actions = [list(map(float, a)) for a in cfg["actions"]]
        self.skip = int(cfg["frame_skip"])
        self.names = {}
        self.new_names = []
        self.last_state = None

    def describe(self):
        g = self.g
        return {
            "buttons": self.buttons,
            "scenario_buttons": self.scenario_buttons,
            "game_variables": self.var_names,
            "width": g.get_screen_width(),
            "height": g.get_screen_height(),
            "episode_timeout": g.get_episode_timeout(),
            "pid": os.getpid(),
        }

    def name_idx(self, name):
        i = self.names.get(name)
        if i is None:
            i = len(self.names)
            self.names[name] = i
            self.new_names.append(name)
        return i

    def reset(self, seed):
        g = self.g
        self.last_state = None
        g.set_seed(seed & 0x7FFFFFFF)
        g.new_episode()
        if self.god:
            g.send_game_command("god")
        return self.observe(0.0, sectors=bool(self.cfg["sectors"]))

    def step(self, idx):
        if not 0 <= idx < len(self.actions):
            raise IndexError("action index %d out of range 0..%d" % (idx, len(self.actions)))
        r = self.g.make_action(self.actions[idx], self.skip)
        return self.observe(r, sectors=False)

    def observe(self, reward, sectors):
        g = self.g
        done = g.is_episode_finished()
        state = None if done else g.get_state()
        if state is None:
            # The engine renders nothing at the end: send the last frame again,
            # so that the Rust side never has to keep a copy of every step.
            state = self.last_state
        else:
            self.last_state = state
        flags = 0
        if done:
            flags |= FLAG_DONE
        if g.is_player_dead():
            flags |= FLAG_DEAD
        if not done and state.game_variables is not None:
            gv = state.game_variables.tolist()
        else:
            gv = [g.get_game_variable(getattr(self.vzd.GameVariable, v)) for v in self.var_names]
        parts = [b"", struct.pack("<%dd" % len(gv), *gv)]
        if state is not None:
            flags |= FLAG_STATE
            parts.append(flat(state.screen_buffer))
            if self.cfg["depth"]:
                parts.append(flat(state.depth_buffer))
            if self.cfg["labels"]:
                parts.append(flat(state.labels_buffer))
                labs = state.labels
                ni = self.name_idx
                lp = LABEL.pack
                parts.append(struct.pack("<H", len(labs)))
                # __getstate__ returns all fields in one call, 2-3x faster than
                # attribute access: (value, x, y, w, h, object_id, ox, oy, oz,
                # angle, pitch, roll, vx, vy, vz, name, category).
                parts.append(
                    b"".join(
                        [lp(t[0], t[5], ni(t[15]), t[1], t[2], t[3], t[4], t[6], t[7], t[8])
                         for t in [l.__getstate__() for l in labs]]
                    )
                )
            if self.cfg["objects"]:
                objs = state.objects
                ni = self.name_idx
                op = OBJECT.pack
                parts.append(struct.pack("<H", len(objs)))
                # (id, _, x, y, z, angle, pitch, roll, vx, vy, vz, name, category)
                parts.append(
                    b"".join([op(t[0], ni(t[11]), t[2], t[3], t[4], t[5]) for t in [o.__getstate__() for o in objs]])
                )
            if sectors:
                flags |= FLAG_SECTORS
                secs = state.sectors
                out = [struct.pack("<H", len(secs))]
                for s in secs:
                    lines = s.lines
                    out.append(SECTOR.pack(s.floor_height, s.ceiling_height, len(lines)))
                    for ln in lines:
                        out.append(LINE.pack(ln.x1, ln.y1, ln.x2, ln.y2, 1 if ln.is_blocking else 0))
                parts.append(b"".join(out))
        names = self.new_names
        tail = [struct.pack("<H", len(names))]
        for n in names:
            b = n.encode("utf-8")
            tail.append(bytes([len(b)]) + b)
        self.new_names = []
        parts.append(b"".join(tail))
        parts[0] = HEAD.pack(0, flags, 0, g.get_episode_time(), reward, g.get_total_reward(), len(gv))
        return parts


def serve():
    signal.signal(signal.SIGTERM, kill_group)
    threading.Thread(target=watchdog, args=(os.getppid(),), daemon=True).start()
    game = None
    try:
        while True:
            (n,) = struct.unpack("<I", read_exact(4))
            msg = read_exact(n)
            op, payload = msg[0], msg[1:]
            try:
                if op == OP_STEP:
                    (idx,) = struct.unpack("<I", payload)
                    write_all(game.step(idx))
                elif op == OP_RESET:
                    (seed,) = struct.unpack("<Q", payload)
                    write_all(game.reset(seed))
                elif op == OP_INIT:
                    game = Game(json.loads(payload.decode("utf-8")))
                    write_all([bytes([0]), json.dumps(game.describe()).encode()])
                elif op == OP_CLOSE:
                    if game is not None:
                        game.g.close()
                    write_all([bytes([0])])
                    os._exit(0)
                else:
                    reply_error("unknown opcode %d" % op)
            except (IndexError, ValueError, KeyError, TypeError, AttributeError) as e:
                reply_error("%s: %s" % (type(e).__name__, e))
            except Exception as e:  # the engine itself failed: report, then die
                reply_error("engine: %s: %s" % (type(e).__name__, e))
                raise
    except BaseException:
        kill_group()


class XorShift:
    """The same generator as `slamdoom_doom::policy::Rng`, so that the
    reference loop takes exactly the actions the Rust loop takes."""

    M = (1 << 64) - 1

    def __init__(self, seed):
        self.s = ((seed * 0x9E3779B97F4A7C15) & self.M) | 1

    def next_u64(self):
        x = self.s
        x ^= x >> 12
        x ^= (x << 25) & self.M
        x ^= x >> 27
        self.s = x
        return (x * 0x2545F4914F6CDD1D) & self.M

    def below(self, n):
        return int((self.next_u64() >> 11) / float(1 << 53) * n)


def bench(cfg, steps):
    """Reference loop: the same engine settings, actions, episode seeds and
    reads as the Rust benchmark, in one process, with idiomatic attribute
    access (what a Python user writes)."""
    game = Game(cfg)
    g = game.g
    rng = XorShift(0)
    acts = game.actions
    def read_sectors():
        if cfg["sectors"]:
            _ = [(s.floor_height, s.ceiling_height, [(l.x1, l.y1, l.x2, l.y2, l.is_blocking) for l in s.lines])
                 for s in g.get_state().sectors]

    g.set_seed(1)
    g.new_episode()
    t0 = time.perf_counter()
    read_sectors()
    for _ in range(steps):
        g.make_action(acts[rng.below(len(acts))], game.skip)
        if g.is_episode_finished():
            g.set_seed(rng.next_u64() & 0x7FFFFFFF)
            g.new_episode()
            read_sectors()
        s = g.get_state()
        gv = s.game_variables.tolist()
        _ = bytes(s.screen_buffer.data)
        if cfg["depth"]:
            _ = bytes(s.depth_buffer.data)
        if cfg["labels"]:
            _ = bytes(s.labels_buffer.data)
            _ = [(l.value, l.object_id, l.object_name, l.x, l.y, l.width, l.height,
                  l.object_position_x, l.object_position_y, l.object_position_z) for l in s.labels]
        if cfg["objects"]:
            _ = [(o.id, o.name, o.position_x, o.position_y, o.position_z, o.angle) for o in s.objects]
        _ = gv[1] / 100.0 + gv[0]
    dt = time.perf_counter() - t0
    g.close()
    os.write(PROTO_OUT, (json.dumps({"steps": steps, "seconds": dt, "sps": steps / dt}) + "\n").encode())


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "--bench":
        bench(json.loads(sys.argv[2]), int(sys.argv[3]))
    else:
        serve()
