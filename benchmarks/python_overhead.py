#!/usr/bin/env python3
"""The cost of calling lvla from Python: Policy.act and Env.step through the module against the
same calls made from C++ (lvla._timing's loops, compiled into the same module, so both sides run
the same machine code), side by side in one process at batch 1.

Each repetition times `--calls` calls of each, one after the other (the order alternating between
repetitions, so that drift in the machine's load falls on both); per repetition the median call,
then the median over repetitions and the median of the per-repetition ratios Python / C++.
Run by scripts/bench.sh (PYTHONPATH=build/bench/python).
"""
import argparse
import pathlib
import platform
import statistics
import time

import numpy as np

import lvla

DATA = pathlib.Path(__file__).resolve().parents[1] / "data"


def python_act(policy, image, instruction, state, rng, n):
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        policy.act(image, instruction, state, rng=rng)
        out.append(time.perf_counter() - t0)
    return out


def python_step(env, action, n):
    out = []
    env.reset(seed=0)
    for _ in range(n):
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        out.append(time.perf_counter() - t0)
        if terminated or truncated:
            env.reset()
    return out


def compare(name, py_fn, cpp_fn, reps):
    py_med, cpp_med, ratios = [], [], []
    for r in range(reps):
        if r % 2 == 0:
            p, c = statistics.median(py_fn()), statistics.median(cpp_fn())
        else:
            c, p = statistics.median(cpp_fn()), statistics.median(py_fn())
        py_med.append(p)
        cpp_med.append(c)
        ratios.append(p / c)
    p, c, ratio = statistics.median(py_med), statistics.median(cpp_med), statistics.median(ratios)
    print(f"| {name} | {1e3 * c:.3f} | {1e3 * p:.3f} | {1e6 * (p - c):+.1f} | {ratio:.4f} | {100 * (ratio - 1):+.2f} % |")
    return ratio


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=str(DATA / "backbone.safetensors"))
    ap.add_argument("--task", default="pick_up_red_cube")
    ap.add_argument("--calls", type=int, default=60, help="calls per repetition and side")
    ap.add_argument("--reps", type=int, default=9, help="repetitions")
    args = ap.parse_args()

    policy = lvla.Policy(args.policy)
    env = lvla.sim.Env(args.task, image_size=policy.image_size, state_layout=policy.state_layout)
    obs, _ = env.reset(seed=0)
    image, state, instruction = obs["agentview_rgb"], obs["state"], env.instruction
    action = np.zeros(7)
    rng = lvla.Rng(0)
    n = args.calls
    print(f"lvla {lvla.__version__}, Python {platform.python_version()}, NumPy {np.__version__}, "
          f"{lvla.num_threads()} lvla thread(s), {args.reps} repetitions of {n} calls per side, batch 1")
    print("| call | C++ median (ms) | Python median (ms) | Python - C++ (us) | ratio | overhead |")
    print("|---|---|---|---|---|---|")
    act = compare(f"Policy.act ({policy.image_size}x{policy.image_size}, H={policy.horizon}, "
                  f"{policy.inference_steps} steps)",
                  lambda: python_act(policy, image, instruction, state, rng, n),
                  lambda: lvla._timing.act_loop(policy, image, instruction, state, n), args.reps)
    step = compare(f"Env.step ({args.task}, {policy.image_size}x{policy.image_size} camera)",
                   lambda: python_step(env, action, n), lambda: lvla._timing.step_loop(env, action, n), args.reps)
    worst = max(act, step)
    print(f"python_overhead: act {100 * (act - 1):+.2f} %, step {100 * (step - 1):+.2f} % "
          f"({'within' if worst <= 1.05 else 'above'} the 5 % target)")


if __name__ == "__main__":
    main()
