"""RLlib PPO on slamdoom's deathmatch with the oracle semantic map.

    python python/examples/rllib_ppo.py --iterations 50            # this machine
    python python/examples/rllib_ppo.py --address auto --env-runners 32 --iterations 500

The first line runs Ray on this machine (the driver samples its own games
when --env-runners is 0). The second joins a running Ray cluster (`ray start
--head` on one machine, `ray start --address HEAD:6379` on the others, each
with slamdoom installed) and spreads the games over 32 env runners across
its machines; nothing else changes. The observation is ``obs="planes"``: FPV
and map as the two channels of one 84x84 image (scaled to floats), RLlib's
CNN encoder input.
Prints one JSON line per iteration.
"""

import argparse
import json

import ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.tune.registry import register_env


def make_env(config):
    import gymnasium as gym
    import numpy as np

    import slamdoom

    env = slamdoom.DoomEnv(obs="planes", **config)
    # RLlib's CNN encoder takes floats: scale the uint8 planes to [0, 1].
    space = gym.spaces.Box(0.0, 1.0, env.observation_space.shape, np.float32)
    return gym.wrappers.TransformObservation(env, lambda o: o.astype(np.float32) / 255.0, space)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--batch", type=int, default=2000, help="train batch per iteration, env steps")
    ap.add_argument("--env-runners", type=int, default=0)
    ap.add_argument("--address", default=None, help="a Ray cluster to join ('auto'); default: Ray on this machine")
    ap.add_argument("--map", default="oracle")
    a = ap.parse_args()
    ray.init(address=a.address, include_dashboard=False, log_to_driver=False)
    register_env("slamdoom-deathmatch", make_env)
    config = (
        PPOConfig()
        .environment("slamdoom-deathmatch", env_config={"map": a.map})
        .env_runners(num_env_runners=a.env_runners, rollout_fragment_length="auto")
        .training(train_batch_size_per_learner=a.batch, minibatch_size=min(256, a.batch), num_epochs=2, lr=2.5e-4)
        .rl_module(
            model_config=DefaultModelConfig(
                conv_filters=[[16, 8, 4], [32, 4, 2], [64, 3, 2]],
                conv_activation="relu",
                head_fcnet_hiddens=[256],
            )
        )
    )
    algo = config.build_algo()
    for i in range(a.iterations):
        r = algo.train()
        runners = r.get("env_runners", {})
        print(
            json.dumps(
                {
                    "iteration": i + 1,
                    "env_steps": r.get("num_env_steps_sampled_lifetime"),
                    "episode_return_mean": runners.get("episode_return_mean"),
                }
            ),
            flush=True,
        )
    algo.stop()
    ray.shutdown()


if __name__ == "__main__":
    main()
