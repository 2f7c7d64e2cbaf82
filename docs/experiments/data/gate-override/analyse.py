#!/usr/bin/env python3
"""SR of final LifelongVLA policies evaluated with the gate's alpha overridden (lvla_rollouts
--gate-alpha), and each override's SR difference from the learned gate, paired on the same
episodes (seeds, tasks, episode seeds and sampler), with a bootstrap interval over seeds and each
task's episodes (lvla/lifelong/intervals.hpp's scheme).
Usage: analyse.py DIR [--compact OUT.json]  (DIR holds lvla_rollouts' seed<S>_<setting>.json for
settings learned, 0, 1, oracle; --compact also writes every episode's outcome, per setting, seed
and task, as strings of 0 and 1), or analyse.py OUTCOMES.json (such a compact file)."""
import glob, json, random, re, sys

def main():
    d = sys.argv[1]
    runs = {}
    if d.endswith(".json"):
        c = json.load(open(d))
        names = c["tasks"]
        for g, per in c["outcomes"].items():
            runs[g] = {int(s): [[int(ch) for ch in t] for t in ts] for s, ts in per.items()}
    else:
        for f in sorted(glob.glob(f"{d}/seed*_*.json")):
            s, g = re.match(r".*/seed(\d+)_(\w+)\.json", f).groups()
            j = json.load(open(f))
            runs.setdefault(g, {})[int(s)] = [[int(e["success"]) for e in t["episodes"]] for t in j["tasks"]]
            names = [t["task"] for t in j["tasks"]]
    if len(sys.argv) > 3 and sys.argv[2] == "--compact":
        out = {"tasks": names, "outcomes": {g: {str(s): ["".join(map(str, t)) for t in ts] for s, ts in per.items()}
                                            for g, per in runs.items()}}
        json.dump(out, open(sys.argv[3], "w"), indent=1)
    seeds = sorted(runs["learned"])
    sr = lambda o: sum(sum(t) / len(t) for t in o) / len(o)
    def boot(a, b):
        rng = random.Random(0)
        est = sum(sr(a[s]) - sr(b[s]) for s in seeds) / len(seeds)
        st = []
        for _ in range(4000):
            tot = 0.0
            for _ in seeds:
                s = rng.choice(seeds)
                x = 0.0
                for ta, tb in zip(a[s], b[s]):
                    idx = [rng.randrange(len(ta)) for _ in ta]
                    x += sum(ta[i] - tb[i] for i in idx) / len(ta)
                tot += x / len(a[s])
            st.append(tot / len(seeds))
        st.sort()
        return est, st[int(0.025 * len(st))], st[int(0.975 * len(st)) - 1]
    label = {"learned": "learned gate", "0": "alpha = 0 (short-term only)", "1": "alpha = 1 (long-term only)",
             "oracle": "oracle (1 on tasks 1-9, 0 on task 10)"}
    print("| gate | SR per seed | mean SR | - learned, paired | 95 % interval |")
    print("|---|---|---|---|---|")
    for g in ["learned", "0", "1", "oracle"]:
        per = [100 * sr(runs[g][s]) for s in seeds]
        if g == "learned":
            print(f"| {label[g]} | {', '.join(f'{v:.1f}' for v in per)} | {sum(per) / len(per):.1f} | | |")
            continue
        e, lo, hi = boot(runs[g], runs["learned"])
        print(f"| {label[g]} | {', '.join(f'{v:.1f}' for v in per)} | {sum(per) / len(per):.1f} | {100 * e:+.1f} | [{100 * lo:+.1f}, {100 * hi:+.1f}] |")
    print("\nPer task, mean over seeds (%):\n")
    print("| task | " + " | ".join(label[g] for g in ["learned", "0", "1", "oracle"]) + " |")
    print("|---|---|---|---|---|")
    for i, n in enumerate(names):
        cells = [100 * sum(sum(runs[g][s][i]) / len(runs[g][s][i]) for s in seeds) / len(seeds) for g in ["learned", "0", "1", "oracle"]]
        print(f"| {i + 1} {n} | " + " | ".join(f"{c:.1f}" for c in cells) + " |")

if __name__ == "__main__":
    main()
