"""``slamdoom.vector.make``: several games stepped in parallel, natively.

The games run in their own engine processes and are stepped together by
the Rust ``EnvPool``: each game on a thread of its own, which encodes its
frame (and builds its reconstructed map) as soon as its engine replies,
while the other engines still run; a step hands Python one buffer per kind
of data for all the games. Finished
episodes are reset in the same step (Gymnasium's ``AutoresetMode.SAME_STEP``):
the returned observation is the next episode's first, and the terminal one
is in ``infos["final_obs"]`` (with ``infos["final_info"]``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native
from .env import observation_space, spec_json, to_obs


class SlamdoomVectorEnv(VectorEnv):
    """``num_envs`` games of one configuration (see ``DoomEnv`` for the spaces)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs, scenario="deathmatch", map=None, actions="paper", obs="dict", seed=0, **kwargs):
        resolution = kwargs.get("resolution", (320, 240))
        self._obs_form = obs
        self._pool = _native.Pool(spec_json(scenario, map, actions, obs, **kwargs), int(num_envs), int(seed))
        self.num_envs = int(num_envs)
        self.single_observation_space = observation_space(obs, map is not None, resolution)
        self.single_action_space = gym.spaces.Discrete(self._pool.num_actions)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.action_names = list(self._pool.action_names)
        self._closed = False

    def _obs(self, planes, rgb):
        """The batched observation from the native buffers (one array per key)."""
        n = self.num_envs
        if self._obs_form == "rgb":
            return np.frombuffer(rgb, np.uint8).reshape(n, *self.single_observation_space.shape).copy()
        a = np.frombuffer(planes, np.uint8).reshape(n, -1, 84, 84)
        if self._obs_form == "planes":
            return np.ascontiguousarray(a.transpose(0, 2, 3, 1))
        out = {"fpv": a[:, 0, :, :, None].copy()}
        if a.shape[1] > 1:
            out["map"] = a[:, 1, :, :, None].copy()
        return out

    def _infos(self, vars, poses):
        """Every game's info, batched as Gymnasium's ``VectorEnv`` does it
        (an array per key and its ``_key`` mask)."""
        n = self.num_envs
        v = np.asarray(vars, np.float64).reshape(n, 4)
        every = np.ones(n, np.bool_)
        infos = {}
        for k, name in enumerate(("kills", "health", "ammo", "armor")):
            infos[name] = v[:, k].copy()
            infos["_" + name] = every.copy()
        if poses is not None:
            infos["pose"] = np.asarray(poses, np.float64).reshape(n, 4)
            infos["_pose"] = every.copy()
        return infos

    def _unpack(self, out):
        planes, rgb, rewards, terminated, truncated, vars, poses, events = out
        obs = self._obs(planes, rgb)
        infos = self._infos(vars, poses)
        for i, final, episode, restarted in events:
            extra = {}
            if final is not None:
                fd, finfo = final
                extra["final_obs"] = to_obs(fd, self._obs_form)
                extra["final_info"] = finfo
            if episode is not None:
                extra["episode"] = episode
            if restarted:
                extra["engine_restarted"] = True
            infos = self._add_info(infos, extra, i)
        return obs, rewards, terminated, truncated, infos

    def reset(self, *, seed=None, options=None):
        if isinstance(seed, (list, tuple)):
            seed = seed[0]
        super().reset(seed=seed)
        if seed is None and not hasattr(self, "_seeded"):
            seed = int(self.np_random.integers(0, 2**62))
        self._seeded = True
        obs, _, _, _, infos = self._unpack(self._pool.reset(None if seed is None else int(seed)))
        return obs, infos

    def step(self, actions):
        actions = np.asarray(actions).reshape(self.num_envs)
        obs, rewards, terminated, truncated, infos = self._unpack(self._pool.step(actions.tolist()))
        return (
            obs,
            np.asarray(rewards, np.float64),
            np.asarray(terminated, np.bool_),
            np.asarray(truncated, np.bool_),
            infos,
        )

    def restarts(self):
        """Engines restarted after a crash so far."""
        return self._pool.restarts()

    def worker_pids(self):
        """The engine workers' process ids (empty once closed)."""
        return self._pool.worker_pids()

    def close_extras(self, **kwargs):
        if not self._closed:
            self._pool.close()
            self._closed = True

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def make(num_envs=2, **kwargs):
    """A native vectorised environment: ``make(num_envs=8, map="oracle")``;
    keyword arguments as ``DoomEnv``'s, plus ``seed`` (the root of every
    game's episode seeds)."""
    return SlamdoomVectorEnv(num_envs, **kwargs)
