#!/usr/bin/env python3
"""LifelongVLA before and after the AdamW fix on the same first 5 episodes of every task.

Reads the old runs' run.json (accuracy matrix; 5 episodes per task) and the new runs'
final_episode_success (25 episodes per task, the first 5 the old ones), and prints per seed the
SR on those 5 episodes and the new-minus-old difference with a bootstrap interval over seeds and,
within each (seed, task), over the 5 episodes of each run (drawn independently for the two runs:
the old runs did not record per-episode outcomes, so the interval is not paired within a task).
Usage: compare.py OLD_RUNS_DIR NEW_RUNS_DIR [--seeds 0,1,2]
"""
import json, random, sys

def main():
    old_dir, new_dir = sys.argv[1], sys.argv[2]
    seeds = [0, 1, 2]
    if len(sys.argv) > 4 and sys.argv[3] == "--seeds":
        seeds = [int(s) for s in sys.argv[4].split(",")]
    old, new = {}, {}
    for s in seeds:
        o = json.load(open(f"{old_dir}/lifelong_vla_seed{s}/run.json"))
        n = json.load(open(f"{new_dir}/lifelong_vla_seed{s}/run.json"))
        ok = [round(v * o["eval_episodes"]) for v in o["accuracy"][-1]]
        if o["eval_episodes"] != 5:
            sys.exit("the old runs must have 5 episodes per task")
        old[s] = [[1] * k + [0] * (5 - k) for k in ok]
        new[s] = [[int(c) for c in t[:5]] for t in n["final_episode_success"]]
    sr = lambda runs, s: sum(sum(t) / len(t) for t in runs[s]) / len(runs[s])
    print("| seed | SR before (5 episodes / task) | SR after, same episodes | after, all 25 episodes |")
    print("|---|---|---|---|")
    for s in seeds:
        n = json.load(open(f"{new_dir}/lifelong_vla_seed{s}/run.json"))
        full = sum(t.count("1") / len(t) for t in n["final_episode_success"]) / 10
        print(f"| {s} | {100 * sr(old, s):.1f} | {100 * sr(new, s):.1f} | {100 * full:.1f} |")
    est = sum(sr(new, s) - sr(old, s) for s in seeds) / len(seeds)
    rng = random.Random(0)
    stats = []
    for _ in range(4000):
        tot = 0.0
        for _ in seeds:
            s = rng.choice(seeds)
            d = 0.0
            for a, b in zip(new[s], old[s]):
                d += sum(rng.choice(a) for _ in a) / len(a) - sum(rng.choice(b) for _ in b) / len(b)
            tot += d / len(new[s])
        stats.append(tot / len(seeds))
    stats.sort()
    lo, hi = stats[int(0.025 * len(stats))], stats[int(0.975 * len(stats)) - 1]
    print(f"\nafter - before on the same episodes: {100 * est:+.1f} points, 95 % interval [{100 * lo:+.1f}, {100 * hi:+.1f}]")

if __name__ == "__main__":
    main()
