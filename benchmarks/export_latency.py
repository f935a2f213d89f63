"""
Per-decision latency of an exported policy: torch eager vs TorchScript vs onnxruntime, batch 1.

Run: ``python benchmarks/export_latency.py`` (about 2 minutes on one core; ``--quick`` for a smoke run).
For each setting a model is built by ``AGDQN(policy, env)`` with the policy's defaults (untrained weights:
latency does not depend on them), exported with :func:`sb3_agdqn.export.export_policy` to ONNX and
TorchScript, and one decision with the state fed back is timed in four ways:

- ``predict``: ``model.policy.predict(obs, state, episode_start)``, what an SB3 user calls (numpy in and out,
  state validation, episode-start reset);
- ``eager``: the exported function in eager torch, ``ExportableQPolicy(q_net)(obs, *state)`` on tensors,
  under ``torch.no_grad()``;
- ``torchscript``: the traced module (``torch.jit.load``), on tensors, under ``torch.no_grad()``;
- ``onnxruntime``: ``InferenceSession.run`` with numpy inputs (CPU execution provider).

Each is the median of ``--reps`` calls after a warm-up, the four runtimes taking turns call by call so that
load from other processes hits all alike. Everything runs on ``--threads`` threads (default 1: torch's
intra-op threads and onnxruntime's ``intra_op_num_threads``).

Settings: every alias at 64x64 (AG-DQN with the CPU config, 4 glimpses of 16 px) and on a 4-dim vector
(CartPole) for the vector aliases; AG-DQN (16 glimpses of 32 px) and DRQN at the paper's 227x227.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.envs import FakeImageEnv

from sb3_agdqn import AGDQN
from sb3_agdqn.export import ExportableQPolicy, export_policy, state_input_names

# (label, policy alias, observation: image side or 0 for a vector, policy_kwargs)
SETTINGS: list[tuple[str, str, int, dict[str, Any]]] = [
    ("AG-DQN 4x16px", "AGDQNPolicy", 64, dict(n_glimpses=4, glimpse_size=16)),
    ("DARQN", "DARQNPolicy", 64, {}),
    ("DRQN", "DRQNPolicy", 64, {}),
    ("Double DQN (CnnPolicy)", "CnnPolicy", 64, {}),
    ("MlpDRQNPolicy", "MlpDRQNPolicy", 0, {}),
    ("MlpPolicy", "MlpPolicy", 0, {}),
    ("AG-DQN 16x32px", "AGDQNPolicy", 227, dict(n_glimpses=16, glimpse_size=32)),
    ("DRQN", "DRQNPolicy", 227, {}),
]
RUNTIMES = ("predict", "eager", "torchscript", "onnxruntime")


def make_env(size: int) -> gym.Env:
    """A random-image env of ``size`` px with 3 actions, or CartPole for ``size == 0``."""
    if size == 0:
        return gym.make("CartPole-v1")
    env = FakeImageEnv(screen_height=size, screen_width=size, n_channels=3, discrete=True)
    env.action_space = gym.spaces.Discrete(3)
    return env


def runtimes(model: AGDQN, obs: np.ndarray, folder: Path, threads: int) -> dict[str, Callable[[], None]]:
    """One closure per runtime that makes one decision and feeds the state back."""
    import onnxruntime as ort

    q_net = model.policy.q_net
    onnx_paths = export_policy(q_net, folder / "policy.onnx", "onnx")
    ts_paths = export_policy(q_net, folder / "policy.pt", "torchscript")
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(str(onnx_paths["model"]), options, providers=["CPUExecutionProvider"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch 2.13 deprecates torch.jit.load
        scripted = th.jit.load(str(ts_paths["model"]))
    eager = ExportableQPolicy(q_net)
    batch = obs[None]
    batch_t = th.as_tensor(batch)
    initial = dict(np.load(onnx_paths["initial_state"]))
    memory: dict[str, Any] = {
        "predict": None,
        "eager": [th.as_tensor(v) for v in initial.values()],
        "torchscript": [th.as_tensor(v) for v in initial.values()],
        "onnxruntime": initial,
    }
    start = np.zeros((1,), dtype=bool)

    def run_predict() -> None:
        _, memory["predict"] = model.policy.predict(obs, state=memory["predict"], episode_start=start)

    def run_eager() -> None:
        with th.no_grad():
            _, *memory["eager"] = eager(batch_t, *memory["eager"])

    def run_torchscript() -> None:
        with th.no_grad():
            _, *memory["torchscript"] = scripted(batch_t, *memory["torchscript"])

    def run_onnx() -> None:
        _, *state = session.run(None, {"obs": batch, **memory["onnxruntime"]})
        memory["onnxruntime"] = dict(zip(state_input_names(len(state)), state))

    return {"predict": run_predict, "eager": run_eager, "torchscript": run_torchscript, "onnxruntime": run_onnx}


def measure(calls: dict[str, Callable[[], None]], reps: int, warmup: int) -> dict[str, float]:
    """Median seconds per call of each runtime, the runtimes taking turns."""
    for _ in range(warmup):
        for call in calls.values():
            call()
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(reps):
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=200, help="timed calls per runtime and setting")
    parser.add_argument("--warmup", type=int, default=10, help="untimed calls first")
    parser.add_argument("--threads", type=int, default=1, help="torch and onnxruntime intra-op threads")
    parser.add_argument("--quick", action="store_true", help="smoke run: 5 reps, 1 warm-up")
    args = parser.parse_args()
    reps, warmup = (5, 1) if args.quick else (args.reps, args.warmup)
    if reps < 1 or warmup < 0 or args.threads < 1:
        parser.error("--reps and --threads must be >= 1, --warmup >= 0")
    th.set_num_threads(args.threads)
    import onnxruntime

    print(f"torch {th.__version__}, onnxruntime {onnxruntime.__version__}, {args.threads} thread(s), "
          f"median of {reps} decisions at batch 1 (ms)\n")
    print("| policy | input | " + " | ".join(RUNTIMES) + " | onnxruntime / eager |")
    print("| --- | --- | " + " | ".join("---:" for _ in RUNTIMES) + " | ---: |")
    for label, alias, size, kwargs in SETTINGS:
        env = make_env(size)
        model = AGDQN(alias, env, policy_kwargs=kwargs, buffer_size=64, seed=0, device="cpu")
        obs, _ = env.reset(seed=0)
        with tempfile.TemporaryDirectory() as tmp:
            medians = measure(runtimes(model, obs, Path(tmp), args.threads), reps, warmup)
        shape = f"{size}x{size}x3 uint8" if size else f"{obs.shape[0]} float32"
        cells = " | ".join(f"{1000 * medians[name]:.3f}" for name in RUNTIMES)
        print(f"| {label} | {shape} | {cells} | {medians['onnxruntime'] / medians['eager']:.2f}x |", flush=True)
        env.close()


if __name__ == "__main__":
    main()
