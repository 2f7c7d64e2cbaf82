#!/usr/bin/env python3
"""A Gymnasium-style rollout of the shipped backbone on one task of the bundled simulator.

The policy predicts a chunk of actions from each observation; the loop executes the first
`--replan` of them before it asks again, the way LIBERO evaluations run a chunked policy.

    PYTHONPATH=build/test/python python3 examples/python/rollout.py --task pick_up_red_cube
"""
import argparse
import pathlib
import statistics
import time

import lvla

DATA = pathlib.Path(__file__).resolve().parents[2] / "data"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=str(DATA / "backbone.safetensors"), help="policy checkpoint (.safetensors)")
    ap.add_argument("--task", default="pick_up_red_cube", help="a task name (lvla.sim.task_names('pretrain'))")
    ap.add_argument("--seed", type=int, default=0, help="episode seed (and the sampler's)")
    ap.add_argument("--replan", type=int, default=4, help="actions executed per chunk")
    args = ap.parse_args()

    policy = lvla.Policy(args.policy)
    # the environment renders what the policy reads: its image size and its robot state
    env = lvla.sim.Env(args.task, image_size=policy.image_size, state_layout=policy.state_layout)
    sampler = lvla.Rng(args.seed)
    obs, info = env.reset(seed=args.seed)
    act_ms, done, steps = [], False, 0
    while not done:
        t0 = time.perf_counter()
        chunk = policy.act(obs["agentview_rgb"], env.instruction, obs["state"], rng=sampler)
        act_ms.append(1000 * (time.perf_counter() - t0))
        for action in chunk[: args.replan]:
            obs, reward, terminated, truncated, info = env.step(action.clip(-1, 1))
            steps += 1
            done = terminated or truncated
            if done:
                break
    frame = env.render(128, 128)  # an RGB array for a video or a notebook
    env.close()
    outcome = "success" if info["success"] else "failure"
    print(f"rollout: {args.task} seed {args.seed}: {outcome} after {steps} steps "
          f"(\"{info['instruction']}\", {len(act_ms)} chunks, act median {statistics.median(act_ms):.2f} ms, "
          f"last frame {frame.shape})")


if __name__ == "__main__":
    main()
