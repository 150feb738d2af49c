"""``slamdoom.vector.make``: several games stepped in parallel, natively.

The games run in their own engine processes and are stepped together by
the Rust ``EnvPool`` (one send, one gather: the engines run at the same
time); the reconstructed map is encoded on a thread per game. Finished
episodes are reset in the same step (Gymnasium's ``AutoresetMode.SAME_STEP``):
the returned observation is the next episode's first, and the terminal one
is in ``infos["final_obs"]`` (with ``infos["final_info"]``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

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

    def _batch(self, items):
        out = create_empty_array(self.single_observation_space, self.num_envs)
        return concatenate(self.single_observation_space, items, out)

    def reset(self, *, seed=None, options=None):
        if isinstance(seed, (list, tuple)):
            seed = seed[0]
        super().reset(seed=seed)
        if seed is None and not hasattr(self, "_seeded"):
            seed = int(self.np_random.integers(0, 2**62))
        self._seeded = True
        results = self._pool.reset(None if seed is None else int(seed))
        infos = {}
        obs = []
        for i, (d, info) in enumerate(results):
            obs.append(to_obs(d, self._obs_form))
            infos = self._add_info(infos, info, i)
        return self._batch(obs), infos

    def step(self, actions):
        actions = np.asarray(actions).reshape(self.num_envs)
        results = self._pool.step([int(a) for a in actions])
        obs, infos = [], {}
        rewards = np.zeros(self.num_envs, np.float64)
        terminated = np.zeros(self.num_envs, np.bool_)
        truncated = np.zeros(self.num_envs, np.bool_)
        for i, (d, r, term, trunc, info, final) in enumerate(results):
            obs.append(to_obs(d, self._obs_form))
            rewards[i], terminated[i], truncated[i] = r, term, trunc
            if final is not None:
                fd, finfo = final
                infos = self._add_info(infos, {"final_obs": to_obs(fd, self._obs_form), "final_info": finfo}, i)
            infos = self._add_info(infos, info, i)
        return self._batch(obs), rewards, terminated, truncated, infos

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
