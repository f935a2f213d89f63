"""
CI check of the README quick-start in a *core-only* install (``pip install torch==2.13.0 -e .``).

It runs the README's code as written (UAVObstacleAvoidanceSmall-v0, AGDQNPolicy with 4 glimpses of 16 px,
``learn(progress_bar=True)``, save, load, recurrent ``predict``) with a tiny budget: 300 steps, training from
step 100 (``learning_starts=100``) so that gradient steps run too. Any missing core dependency (tqdm and rich
for the progress bar) fails it. Usage::

    python .ci/quickstart.py
"""

import sys
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

import uav_env  # noqa: F401  # registers the environment ids
from sb3_agdqn import AGDQN

TOTAL_TIMESTEPS = 300
LEARNING_STARTS = 100


def main() -> int:
    """Run the quick-start; raise on any failure."""
    th.set_num_threads(1)
    env = gym.make("UAVObstacleAvoidanceSmall-v0")  # 64x64 RGB, Discrete(3): left, right, forward; 20 steps
    model = AGDQN(
        "AGDQNPolicy", env, policy_kwargs=dict(n_glimpses=4, glimpse_size=16), learning_starts=LEARNING_STARTS
    )
    model.learn(total_timesteps=TOTAL_TIMESTEPS, progress_bar=True)
    assert model.num_timesteps == TOTAL_TIMESTEPS, model.num_timesteps
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "agdqn_uav.zip"
        model.save(path)
        model = AGDQN.load(path, env=env)
    obs, _ = env.reset(seed=0)
    state, episode_start = None, np.ones((1,), dtype=bool)
    action, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=True)
    assert env.action_space.contains(int(action)), action
    assert state is not None and len(state) == 5 and state[-1].shape == (1, 4, 2), [s.shape for s in state]
    env.close()
    print(f"quick-start OK: {TOTAL_TIMESTEPS} steps, action {int(action)}, state shapes {[s.shape for s in state]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
