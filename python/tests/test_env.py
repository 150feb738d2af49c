"""The Gymnasium environment against the real engine."""

import gc
import signal
import subprocess
import sys
import textwrap
import time

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import slamdoom
from conftest import alive


def test_the_readme_line_works():
    env = gym.make("slamdoom/Deathmatch-v0", map="oracle")
    obs, info = env.reset(seed=1)
    step = env.step(env.action_space.sample())
    assert isinstance(step[1], float)
    assert set(obs) == {"fpv", "map"} and obs["fpv"].shape == (84, 84, 1) and obs["map"].dtype == np.uint8
    assert {"kills", "health", "ammo", "pose"} <= set(info)
    env.close()


@pytest.mark.parametrize("map", [None, "oracle"])
def test_check_env_passes(map):
    env = gym.make("slamdoom/Deathmatch-v0", map=map, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_spaces_are_the_papers():
    env = slamdoom.DoomEnv(map="oracle-localisation")
    assert env.action_space == gym.spaces.Discrete(13)
    assert len(env.action_names) == 13
    assert env.observation_space["map"].shape == (84, 84, 1)
    env.close()
    raw = slamdoom.DoomEnv(obs="rgb")
    obs, _ = raw.reset(seed=2)
    assert obs.shape == (240, 320, 3) and raw.observation_space.contains(obs)
    raw.close()


def test_reset_with_a_seed_replays_the_episode():
    env = slamdoom.DoomEnv(map="oracle")

    def play(seed):
        obs, info = env.reset(seed=seed)
        frames, rewards = [obs["fpv"]], []
        rng = np.random.default_rng(0)
        for _ in range(30):
            obs, r, term, trunc, info = env.step(int(rng.integers(13)))
            frames.append(obs["fpv"])
            rewards.append(r)
            if term or trunc:
                break
        return np.stack(frames), rewards, info["pose"]

    a, b = play(7), play(7)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1] and a[2] == b[2]
    env.close()


def test_episodes_end_as_gymnasium_defines():
    # 80 tics are 20 steps: the time limit truncates, nothing terminates.
    env = slamdoom.DoomEnv(scenario="deathmatch", episode_timeout=80)
    env.reset(seed=3)
    for n in range(1, 100):
        _, _, term, trunc, info = env.step(0)
        if term or trunc:
            break
    assert (term, trunc) == (False, True) and n == 20, (n, term, trunc)
    assert info["episode"]["timed_out"] is True and info["episode"]["steps"] == 20
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.close()


def test_render_shows_the_frame_and_the_map():
    env = slamdoom.DoomEnv(map="oracle", render_mode="rgb_array")
    env.reset(seed=1)
    img = env.render()
    assert img.shape == (240, 320 + 240, 3) and img.dtype == np.uint8
    # The map half is not blank: walls are drawn.
    assert img[:, 320:].std() > 5
    env.close()


def test_bad_arguments_are_refused_with_a_clear_message():
    with pytest.raises(ValueError, match="map='orcale'"):
        slamdoom.DoomEnv(map="orcale")
    with pytest.raises(ValueError, match="actions"):
        slamdoom.DoomEnv(actions="some")
    with pytest.raises(ValueError, match="resolution 100x100"):
        slamdoom.DoomEnv(resolution=(100, 100))
    with pytest.raises(ValueError, match="sigmaa"):
        slamdoom.DoomEnv(map={"kind": "noisy", "sigmaa": 3})
    with pytest.raises(RuntimeError, match="no_such_level"):
        slamdoom.DoomEnv(scenario="no_such_level")
    env = slamdoom.DoomEnv()
    env.reset(seed=1)
    with pytest.raises(ValueError, match="not in Discrete"):
        env.step(13)
    env.close()


def test_close_and_garbage_collection_leave_no_engine_behind():
    env = slamdoom.DoomEnv(map="oracle")
    env.reset(seed=1)
    pid = env.worker_pid()
    assert alive(pid)
    env.close()
    assert not alive(pid)
    env.close()  # idempotent
    env = slamdoom.DoomEnv()
    pid = env.worker_pid()
    del env
    gc.collect()
    deadline = time.time() + 10
    while alive(pid) and time.time() < deadline:
        time.sleep(0.1)
    assert not alive(pid)


def test_ctrl_c_leaves_no_engine_behind():
    script = textwrap.dedent(
        """
        import sys, slamdoom
        env = slamdoom.DoomEnv(map="oracle")
        env.reset(seed=1)
        print(env.worker_pid(), flush=True)
        while True:
            _, _, term, trunc, _ = env.step(0)
            if term or trunc:
                env.reset()
        """
    )
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pid = int(p.stdout.readline())
    assert alive(pid)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert "KeyboardInterrupt" in err, err
    deadline = time.time() + 10
    while alive(pid) and time.time() < deadline:
        time.sleep(0.1)
    assert not alive(pid)


def test_the_reconstructed_map_is_built_from_the_camera(detector):
    env = slamdoom.DoomEnv(map="reconstructed", detector=detector)
    obs, info = env.reset(seed=1)
    # The map's frame is the tracker's own: the agent starts at its origin.
    assert info["pose"][:2] == (0.0, 0.0)
    for _ in range(40):
        obs, _, term, trunc, info = env.step(3)  # turn
        if term or trunc:
            break
    assert obs["map"].std() > 5, "walls were reconstructed"
    env.close()
    with pytest.raises(RuntimeError, match="detector"):
        slamdoom.DoomEnv(map="reconstructed", detector="/no/such/detector")
