#!/usr/bin/env python3
"""Where the fingers first close in the pick-and-place episodes of lvla_rollouts reports.

For every report (JSON, or gzipped JSON) and every task that picks one cube first
(put_red_cube_in_basket, stack_green_on_red, put_blue_cube_on_plate,
put_red_cube_in_drawer_and_close), it splits the episodes into those that lift the task's cube
above 8 cm and those that never do, and prints the median |dx| and |dy| (cm) between the TCP at
the first closing of the fingers and that cube (x: away from the robot, the direction of the
approach; y: across the fingers). Used by docs/results.md ("Why the four tasks fail").

    python3 scripts/grasp_misses.py results/rollouts/*.json
"""
import gzip
import json
import statistics
import sys

TARGET = {
    "put_red_cube_in_basket": "red_cube",
    "stack_green_on_red": "green_cube",
    "put_blue_cube_on_plate": "blue_cube",
    "put_red_cube_in_drawer_and_close": "red_cube",
}
LIFTED_Z = 0.08  # m, as lvla_rollouts' "lifted"


def median_cm(values):
    return 100 * statistics.median(values) if values else float("nan")


def main(paths):
    if not paths:
        sys.exit(__doc__)
    for path in paths:
        try:
            with (gzip.open(path, "rt") if path.endswith(".gz") else open(path)) as f:
                report = json.load(f)
            tasks = report["tasks"]
        except (OSError, ValueError, KeyError) as e:
            sys.exit(f"{path}: not an lvla_rollouts report ({e})")
        missed, lifted, x_larger = [], [], 0
        for task in tasks:
            cube = TARGET.get(task["task"])
            if cube is None:
                continue
            for ep in task["episodes"]:
                close = ep.get("first_close")
                if not close or close.get("step", -1) < 0:
                    continue  # the fingers never closed
                if close["nearest_cube"] == cube:
                    d = close["tcp_minus_cube"]
                else:  # the cube the task needs has not moved: compare with where it ended
                    d = [close["tcp"][i] - ep["end"][cube][i] for i in range(3)]
                d = (abs(d[0]), abs(d[1]))
                if ep["cubes"][cube]["max_z"] > LIFTED_Z:
                    lifted.append(d)
                else:
                    missed.append(d)
                    x_larger += d[0] > d[1]
        print(f"{path}: never lifted {len(missed)} episodes, first closing a median |dx| "
              f"{median_cm([d[0] for d in missed]):.1f} / |dy| {median_cm([d[1] for d in missed]):.1f} cm "
              f"from the cube (x the larger in {x_larger}); lifted {len(lifted)}: "
              f"{median_cm([d[0] for d in lifted]):.1f} / {median_cm([d[1] for d in lifted]):.1f} cm")
        print("  success: " + ", ".join(f"{t['task']} {100 * t['success_rate']:.0f}" for t in tasks))


if __name__ == "__main__":
    main(sys.argv[1:])
