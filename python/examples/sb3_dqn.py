"""Stable-Baselines3 DQN on slamdoom's deathmatch with the oracle semantic map.

    python python/examples/sb3_dqn.py --steps 100000

The observation is a Dict of two 84x84 images (FPV and map): SB3's
MultiInputPolicy gives each a Nature CNN. Prints one JSON line at the end.
"""

import argparse
import json
import time

import gymnasium as gym
from stable_baselines3 import DQN
from stable_baselines3.common.monitor import Monitor

import slamdoom  # noqa: F401  (registers the ids)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--map", default="oracle")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    env = Monitor(gym.make("slamdoom/Deathmatch-v0", map=a.map))
    model = DQN(
        "MultiInputPolicy",
        env,
        buffer_size=min(100_000, a.steps),
        learning_starts=min(1_000, a.steps // 4),
        exploration_fraction=0.2,
        train_freq=4,
        target_update_interval=2_000,
        seed=a.seed,
        verbose=0,
    )
    t0 = time.time()
    model.learn(total_timesteps=a.steps)
    secs = time.time() - t0
    rewards = env.get_episode_rewards()
    print(
        json.dumps(
            {
                "steps": a.steps,
                "episodes": len(rewards),
                "mean_reward": sum(rewards) / len(rewards) if rewards else None,
                "steps_per_s": a.steps / secs,
            }
        )
    )
    env.close()


if __name__ == "__main__":
    main()
