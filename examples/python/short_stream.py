#!/usr/bin/env python3
"""A short lifelong stream from Python: per task, expert demonstrations, training on the shipped
frozen backbone and a closed-loop evaluation of every task seen so far; prints the accuracy matrix
and the metrics. The tiny preset is a smoke test (its numbers mean nothing); use preset='small'
for the figures of docs/results.md.

    PYTHONPATH=build/test/python python3 examples/python/short_stream.py --tasks 2
"""
import argparse
import pathlib

import numpy as np

import lvla

DATA = pathlib.Path(__file__).resolve().parents[2] / "data"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="er", help="a method of lvla.lifelong.methods()")
    ap.add_argument("--preset", default="tiny", choices=lvla.lifelong.presets())
    ap.add_argument("--tasks", type=int, default=2, help="the first n tasks of the lifelong suite")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backbone", default=str(DATA / "backbone.safetensors"))
    args = ap.parse_args()

    (run,) = lvla.lifelong.run_stream(args.method, preset=args.preset, tasks=args.tasks, seeds=[args.seed],
                                      backbone=args.backbone, progress=True)
    print("accuracy matrix a[t][i] (success on task i after training through task t):")
    for name, row in zip(run["order"], run["accuracy"]):
        print(f"  {name:42s}", " ".join("  -  " if np.isnan(v) else f"{100 * v:4.0f}%" for v in row))
    m = run["metrics"]
    print(f"short_stream: {args.method} SR {100 * m['SR']:.1f} %, FOR {100 * m['FOR']:.1f} %, "
          f"ACC_t {np.round(100 * m['ACC_t'], 1).tolist()}, AUC {100 * m['AUC']:.1f} %")


if __name__ == "__main__":
    main()
