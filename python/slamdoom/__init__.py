"""slamdoom: ViZDoom deathmatch with top-down semantic maps, as Gymnasium environments.

    import gymnasium as gym, slamdoom
    env = gym.make("slamdoom/Deathmatch-v0", map="oracle")
    obs, info = env.reset(seed=1)   # obs["fpv"], obs["map"]: uint8 (84, 84, 1)

The games run in engine processes driven by a Rust bridge (``slamdoom._native``);
the map is drawn by the same code the Rust trainer uses. ``slamdoom.vector.make``
steps several games in parallel (Gymnasium's ``VectorEnv``, same-step autoreset).
"""

import os
import sys

# The engine worker runs the interpreter of this environment (it imports
# vizdoom); tell the bridge where it is unless the caller already did.
os.environ.setdefault("SLAMDOOM_VENV", sys.prefix)

import gymnasium  # noqa: E402

from . import _native  # noqa: E402
from .env import MAP_KINDS, DoomEnv, spec_json  # noqa: E402
from . import vector  # noqa: E402

__all__ = ["DoomEnv", "MAP_KINDS", "spec_json", "vector", "scenarios"]

#: Gymnasium ids and their scenarios (any other scenario: ``DoomEnv(scenario=...)``).
IDS = {
    "slamdoom/Deathmatch-v0": "deathmatch",
    "slamdoom/Basic-v0": "basic",
    "slamdoom/HealthGathering-v0": "health_gathering",
    "slamdoom/MyWayHome-v0": "my_way_home",
}

for _id, _scenario in IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point="slamdoom.env:DoomEnv", kwargs={"scenario": _scenario})


def scenarios():
    """The scenario names the installed vizdoom wheel ships."""
    return _native.scenarios()
