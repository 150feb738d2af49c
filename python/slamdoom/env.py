"""``DoomEnv``: one ViZDoom game as a Gymnasium environment, with a semantic map."""

from __future__ import annotations

import json
import os

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _native

#: Map sources by name: ground truth (the paper's OSM rows), ground truth
#: with noise (its NOSM rows), and the agent's own reconstruction (its RSM
#: rows: detector + RGB-D SLAM + depth fusion, no ground truth).
MAP_KINDS = {
    "oracle": {"kind": "oracle"},
    "oracle-localisation": {"kind": "oracle-localisation"},
    "noisy-player-objects": {"kind": "noisy", "target": "player-objects"},
    "noisy-objects": {"kind": "noisy", "target": "objects"},
    "noisy-walls": {"kind": "noisy", "target": "walls"},
    "reconstructed": {"kind": "reconstructed"},
    "reconstructed-localisation": {"kind": "reconstructed-localisation"},
}

OBS_FORMS = ("dict", "planes", "rgb")
ACTION_SETS = ("paper", "all-buttons")
PLANE = (84, 84, 1)


def _map_kind(map):
    if map is None:
        return None
    if isinstance(map, dict):
        return dict(map)
    if isinstance(map, str) and map in MAP_KINDS:
        return dict(MAP_KINDS[map])
    raise ValueError(f"map={map!r}: choose None, one of {sorted(MAP_KINDS)}, or a dict as in a config's [input.map]")


def spec_json(
    scenario="deathmatch",
    map=None,
    actions="paper",
    obs="dict",
    frame_skip=4,
    resolution=(320, 240),
    episode_timeout=None,
    reward="paper",
    god_mode=False,
    egocentric=None,
    detector=None,
    raw=False,
):
    """The JSON spec the Rust side builds a game from (validated there too)."""
    if actions not in ACTION_SETS:
        raise ValueError(f"actions={actions!r}: choose one of {ACTION_SETS}")
    if obs not in OBS_FORMS:
        raise ValueError(f"obs={obs!r}: choose one of {OBS_FORMS}")
    if reward not in ("paper", "engine"):
        raise ValueError(f"reward={reward!r}: choose 'paper' (health/100 + kills) or 'engine'")
    kind = _map_kind(map)
    reconstructed = kind is not None and kind["kind"].startswith("reconstructed")
    if egocentric is None:
        # The reconstructed map's frame is the tracker's own: egocentric is
        # the rendering that means the same for every source (configs/rsm.toml).
        egocentric = reconstructed
    width, height = resolution
    env = {
        "scenario": scenario,
        "width": int(width),
        "height": int(height),
        "frame_skip": int(frame_skip),
        "actions": actions,
        "reward": reward,
        "god_mode": bool(god_mode),
        "episode_timeout": None if episode_timeout is None else int(episode_timeout),
    }
    inp = {"fpv": True, "map": kind, "render": {"egocentric": bool(egocentric)}}
    if reconstructed:
        inp["perception"] = {"detector": detector or os.environ.get("SLAMDOOM_DETECTOR", "models/detector")}
    return json.dumps({"env": env, "input": inp, "raw": bool(raw or obs == "rgb")})


def observation_space(obs, has_map, resolution):
    """The observation space of one game."""
    if obs == "rgb":
        w, h = resolution
        return spaces.Box(0, 255, (h, w, 3), np.uint8)
    if obs == "planes":
        return spaces.Box(0, 255, (84, 84, 2 if has_map else 1), np.uint8)
    parts = {"fpv": spaces.Box(0, 255, PLANE, np.uint8)}
    if has_map:
        parts["map"] = spaces.Box(0, 255, PLANE, np.uint8)
    return spaces.Dict(parts)


def to_obs(d, obs):
    """A native observation dict as the space's arrays."""
    if obs == "rgb":
        return np.frombuffer(d["rgb"], np.uint8).reshape(d["rgb_shape"]).copy()
    if obs == "planes":
        planes = [np.frombuffer(d[k], np.uint8).reshape(84, 84) for k in ("fpv", "map") if k in d]
        return np.stack(planes, axis=-1)
    out = {"fpv": np.frombuffer(d["fpv"], np.uint8).reshape(PLANE).copy()}
    if "map" in d:
        out["map"] = np.frombuffer(d["map"], np.uint8).reshape(PLANE).copy()
    return out


class DoomEnv(gym.Env):
    """One game of ViZDoom (default: the paper's deathmatch) with a semantic map.

    Observations: ``Dict(fpv=Box(uint8, (84, 84, 1)), map=Box(uint8, (84, 84, 1)))``
    (``map`` only with a map source; the channel axis lets CNN policies see
    images); ``obs="planes"``: both in one ``Box(uint8, (84, 84, 2))`` (for
    libraries without Dict observations); ``obs="rgb"``: the raw
    ``(240, 320, 3)`` frame. Actions:
    ``Discrete(13)``, the paper's (``actions="all-buttons"``: one per button
    of the scenario). Reward: the paper's, health change / 100 + kills.
    ``info``: kills, health, ammo, armor, and ``pose`` (x, y, z, yaw of the
    agent on the map) with a map source; at an episode's end, ``episode``.
    ``terminated``: death or the scenario's goal; ``truncated``: the time
    limit (or a crashed engine, restarted at the next reset).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 35 / 4}

    def __init__(self, scenario="deathmatch", map=None, actions="paper", obs="dict", render_mode=None, **kwargs):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: only 'rgb_array' is supported")
        resolution = kwargs.get("resolution", (320, 240))
        self._obs_form = obs
        self.render_mode = render_mode
        spec = spec_json(scenario, map, actions, obs, raw=render_mode == "rgb_array", **kwargs)
        self._game = _native.Game(spec)
        self.observation_space = observation_space(obs, map is not None, resolution)
        self.action_space = spaces.Discrete(self._game.num_actions)
        self.action_names = list(self._game.action_names)
        self._last = None
        self._closed = False

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        engine_seed = int(self.np_random.integers(0, 2**62))
        d, info = self._game.reset(engine_seed)
        self._last = d
        return to_obs(d, self._obs_form), info

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        d, reward, terminated, truncated, info, _ = self._game.step(int(action))
        self._last = d
        return to_obs(d, self._obs_form), float(reward), bool(terminated), bool(truncated), info

    def render(self):
        """The frame and the map side by side (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array" or self._last is None:
            return None
        rgb = np.frombuffer(self._last["rgb"], np.uint8).reshape(self._last["rgb_shape"])
        if "map" not in self._last:
            return rgb.copy()
        h = rgb.shape[0]
        m = np.frombuffer(self._last["map"], np.uint8).reshape(84, 84)
        idx = (np.arange(h) * 84) // h
        big = m[idx][:, idx]
        return np.concatenate([rgb, np.repeat(big[:, :, None], 3, axis=2)], axis=1)

    def close(self):
        if not self._closed:
            self._game.close()
            self._closed = True

    def worker_pid(self):
        """The engine worker's process id (None once closed)."""
        return self._game.worker_pid()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
