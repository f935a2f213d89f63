"""Speed of the UAV environment and the return anchors every agent is judged against.

Run: ``python benchmarks/env_speed.py`` (``--quick`` for a short smoke run). Prints, in one run:

* env steps/s at 227, 84 and 64 px with uniformly random actions (through ``gym.make``, wrappers
  included), with and without the resets that random episodes need; the bare render rate of the same
  scene; their ratio; the reset time (layout generation + placing bodies + one render);
* over 200 evaluation layouts at default difficulty: mean return, success rate and flight distance of a
  uniformly random policy, of always-forward, and of the layout solver's optimal path.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import gymnasium as gym
import numpy as np
import pybullet

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import uav_env  # noqa: E402  (registers the ids)
from uav_env.course import FORWARD, generate_layout, layout_seed  # noqa: E402


def speed(size: int, n_steps: int, n_render: int, n_reset: int) -> dict[str, float]:
    """Steps/s with random actions, bare render rate and reset time at one image size."""
    env = gym.make("UAVObstacleAvoidance-v0", image_size=size)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(50):  # warm up: fill the body pool so no body is created while timing
        env.reset()
    actions = rng.integers(0, 3, size=n_steps).tolist()
    t_reset = 0.0
    n_resets = 0
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            t1 = time.perf_counter()
            env.reset()
            t_reset += time.perf_counter() - t1
            n_resets += 1
    total = time.perf_counter() - t0

    env.reset(seed=1)
    x, y = float(u.position[0]), float(u.position[1])
    t0 = time.perf_counter()
    for _ in range(n_render):
        u.scene.render(x, y)
    render_rate = n_render / (time.perf_counter() - t0)

    t0 = time.perf_counter()
    for _ in range(n_reset):
        env.reset()
    reset_ms = (time.perf_counter() - t0) / n_reset * 1e3
    t0 = time.perf_counter()
    for i in range(n_reset):
        generate_layout(u.course, u.difficulty, layout_seed("train", i))
    layout_ms = (time.perf_counter() - t0) / n_reset * 1e3
    env.close()
    step_rate = n_steps / (total - t_reset)
    return dict(
        size=size,
        steps_per_s=n_steps / total,
        step_only_per_s=step_rate,
        render_per_s=render_rate,
        ratio=step_rate / render_rate,
        ratio_with_resets=(n_steps / total) / render_rate,
        steps_per_episode=n_steps / max(n_resets, 1),
        reset_ms=reset_ms,
        layout_ms=layout_ms,
        render_ms=1e3 / render_rate,
    )


def anchors(env_id: str, n_layouts: int) -> dict[str, dict[str, float]]:
    """Random, always-forward and solver-optimal policies on eval layouts 0..n_layouts-1."""
    env = gym.make(env_id, image_size=32, layout_split="eval", randomize_appearance=False)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    out: dict[str, dict[str, float]] = {}
    for name in ("random", "forward", "optimal"):
        rets, succ, dist, lens = [], [], [], []
        for i in range(n_layouts):
            env.reset(seed=i, options={"layout": i})
            plan = list(u.solve().actions) if name == "optimal" else []
            ret, done, k = 0.0, False, 0
            while not done:
                if name == "random":
                    a = int(rng.integers(3))
                elif name == "forward":
                    a = FORWARD
                else:
                    a = plan[k]
                _, r, term, trunc, info = env.step(a)
                ret += r
                k += 1
                done = term or trunc
            if name == "optimal":  # the env must agree with the solver
                assert info["is_success"] and ret == u.optimal_return(), (i, ret, u.optimal_return())
            rets.append(ret)
            succ.append(info["is_success"])
            dist.append(info["flight_distance"])
            lens.append(k)
        out[name] = dict(ret=float(np.mean(rets)), ret_std=float(np.std(rets)), success=float(np.mean(succ)),
                         distance=float(np.mean(dist)), length=float(np.mean(lens)))
    env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run (smoke test)")
    args = parser.parse_args()
    scale = 0.1 if args.quick else 1.0
    print(f"python {platform.python_version()}, pybullet {pybullet.getAPIVersion()}, numpy {np.__version__}, "
          f"gymnasium {gym.__version__}, {os.cpu_count()} CPUs, TinyRenderer, shadows off")
    print("\n### Speed (UAVObstacleAvoidance-v0 defaults, random actions, gym.make wrappers included)\n")
    print("| image | env steps/s (incl. resets) | env steps/s (step only) | bare render/s | ratio step/render "
          "| ratio incl. resets | steps/episode | reset ms (layout ms + render ms) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for size, n in ((227, 1000), (84, 3000), (64, 4000)):
        n_steps = max(int(n * scale), 50)
        s = speed(size, n_steps, n_render=n_steps, n_reset=max(int(200 * scale), 20))
        print(f"| {size}x{size} | {s['steps_per_s']:.0f} | {s['step_only_per_s']:.0f} | {s['render_per_s']:.0f} "
              f"| {s['ratio']:.2f} | {s['ratio_with_resets']:.2f} | {s['steps_per_episode']:.1f} "
              f"| {s['reset_ms']:.2f} ({s['layout_ms']:.2f} + {s['render_ms']:.2f}) |", flush=True)
    n_layouts = max(int(200 * scale), 10)
    for env_id in ("UAVObstacleAvoidance-v0", "UAVObstacleAvoidanceDynamic-v0"):
        print(f"\n### Anchors: {env_id}, eval layouts 0..{n_layouts - 1} (undiscounted return)\n")
        print("| policy | mean return (std) | success | flight distance m | episode length |")
        print("| --- | --- | --- | --- | --- |")
        for name, a in anchors(env_id, n_layouts).items():
            print(f"| {name} | {a['ret']:.2f} ({a['ret_std']:.1f}) | {a['success']:.1%} | {a['distance']:.2f} "
                  f"| {a['length']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
