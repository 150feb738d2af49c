"""The native vectorised environment against the real engine."""

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import slamdoom
from conftest import alive


def test_a_pool_steps_batches_and_resets_in_the_same_step():
    envs = slamdoom.vector.make(num_envs=2, map="oracle", episode_timeout=40)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, infos = envs.reset(seed=5)
    assert obs["fpv"].shape == (2, 84, 84, 1) and obs["map"].shape == (2, 84, 84, 1)
    assert envs.observation_space.contains(obs)
    assert infos["health"].shape == (2,) and infos["_health"].all()
    ended = 0
    for n in range(1, 30):
        obs, rewards, term, trunc, infos = envs.step(envs.action_space.sample())
        assert rewards.shape == (2,) and rewards.dtype == np.float64
        if (term | trunc).any():
            ended += 1
            # 40 tics are 10 steps: both games time out together, every 10.
            assert n % 10 == 0 and trunc.all() and not term.any(), (n, term, trunc)
            assert infos["_final_obs"].all()
            assert infos["final_obs"][0]["fpv"].shape == (84, 84, 1)
            assert infos["final_info"]["episode"]["steps"][0] == 10
            # The returned observation is already the next episode's first.
            assert not np.array_equal(infos["final_obs"][0]["fpv"], obs["fpv"][0])
    assert ended == 2
    pids = envs.worker_pids()
    assert all(alive(p) for p in pids)
    envs.close()
    assert not any(alive(p) for p in pids)


def test_a_seeded_reset_replays_every_game():
    envs = slamdoom.vector.make(num_envs=2, map="oracle")

    def play():
        obs, _ = envs.reset(seed=11)
        seq = [obs["map"].copy()]
        for k in range(15):
            obs, *_ = envs.step(np.array([k % 13, (k * 5) % 13]))
            seq.append(obs["map"].copy())
        return np.stack(seq)

    assert np.array_equal(play(), play())
    envs.close()


def test_wrong_actions_are_refused():
    envs = slamdoom.vector.make(num_envs=2)
    envs.reset(seed=1)
    with pytest.raises(ValueError, match="out of range"):
        envs.step(np.array([0, 99]))
    envs.close()


def test_the_batched_forms_and_infos():
    envs = slamdoom.vector.make(num_envs=2, map="oracle", obs="planes")
    obs, infos = envs.reset(seed=3)
    assert obs.shape == (2, 84, 84, 2) and obs.flags["C_CONTIGUOUS"]
    assert envs.observation_space.contains(obs)
    assert infos["pose"].shape == (2, 4) and infos["_pose"].all()
    obs2, _, _, _, infos = envs.step(np.array([0, 0]))
    assert infos["kills"].dtype == np.float64 and infos["_kills"].all()
    # Each game's planes are its own: the two games start apart.
    assert not np.array_equal(obs[0, :, :, 1], obs[1, :, :, 1])
    envs.close()
