"""The examples run, on short budgets (the README shows them at full size)."""

import json
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(script, *args, timeout=900):
    p = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args], capture_output=True, text=True, timeout=timeout
    )
    assert p.returncode == 0, p.stderr[-4000:]
    return [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]


def test_stable_baselines3_dqn_trains_on_the_oracle_map():
    (out,) = run("sb3_dqn.py", "--steps", "1000")
    assert out["steps"] == 1000 and out["episodes"] >= 1, out


def test_rllib_ppo_trains_on_ray():
    out = run("rllib_ppo.py", "--iterations", "2", "--batch", "200")
    assert [o["iteration"] for o in out] == [1, 2], out
    assert out[-1]["env_steps"] >= 400, out
