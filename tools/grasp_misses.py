#!/usr/bin/env python3
"""Where the fingers first close in the pick-and-place episodes of lvla_rollouts reports.

For every report (JSON, or gzipped JSON) and every task that picks one cube first
(put_red_cube_in_basket, stack_green_on_red, put_blue_cube_on_plate,
put_red_cube_in_drawer_and_close), it splits the episodes into those that lift the task's cube
above 8 cm and those that never do, and prints the median |dx| and |dy| (cm) between the TCP at
the first closing of the fingers and that cube (x: away from the robot, the direction of the
approach; y: across the fingers). Used by docs/experiments/failure-traces.md ("Why the four tasks fail").

With --tracking it prints, per task instead, how far the TCP at the first closing follows the
cube: the least-squares slope of the TCP's x (and y) on the cube's x (and y) over the episodes
(1: the grasp point moves with the cube, 0: it ignores it), the standard deviations of both,
and the correlation of the TCP's x with the step of the closing. The pretraining tasks that
pick a cube first are included, so a backbone's own rollouts can be compared.

With --signed it prints, per task, the sign of the misses along x: the mean signed dx of every
first closing on the cube; of the episodes that never lift the cube, how many first close
beyond it (dx > 0, farther from the robot than the cube) and the median signed dx and dy; and,
for the tasks that put the cube on or in an object (the red cube, the plate, the basket), where
the cube ends relative to that object in the failed episodes that did lift it (median signed
dx, dy, dz in cm, and how many end beyond it in x). --tracking and --signed are exclusive.

    python3 tools/grasp_misses.py results/rollouts/*.json
    python3 tools/grasp_misses.py --tracking results/rollouts/*.json
    python3 tools/grasp_misses.py --signed results/rollouts/*.json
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
    # pretraining tasks (for a backbone's rollouts, lvla_rollouts --tasks pretrain)
    "pick_up_red_cube": "red_cube",
    "pick_up_blue_cube": "blue_cube",
    "stack_red_on_blue": "red_cube",
    "put_blue_cube_in_basket": "blue_cube",
    "put_green_cube_on_plate": "green_cube",
}
LIFTED_Z = 0.08  # m, as lvla_rollouts' "lifted"
# where the task puts its cube (the lifelong tasks that place it on or in a free object)
DESTINATION = {
    "put_red_cube_in_basket": "basket",
    "stack_green_on_red": "red_cube",
    "put_blue_cube_on_plate": "plate",
}


def median_cm(values):
    return 100 * statistics.median(values) if values else float("nan")


def load(path):
    try:
        with (gzip.open(path, "rt") if path.endswith(".gz") else open(path)) as f:
            return json.load(f)["tasks"]
    except (OSError, ValueError, KeyError) as e:
        sys.exit(f"{path}: not an lvla_rollouts report ({e})")


def closings(task, cube):
    """(tcp, tcp - cube, step) at the first closing of each episode whose fingers closed."""
    for ep in task["episodes"]:
        close = ep.get("first_close")
        if not close or close.get("step", -1) < 0:
            continue  # the fingers never closed
        if close["nearest_cube"] == cube:
            d = close["tcp_minus_cube"]
        else:  # the cube the task needs has not moved: compare with where it ended
            d = [close["tcp"][i] - ep["end"][cube][i] for i in range(3)]
        yield ep, close["tcp"], d, close["step"]


def slope(x, y):
    mx, my = statistics.fmean(x), statistics.fmean(y)
    sxx = sum((a - mx) ** 2 for a in x)
    return sum((a - mx) * (b - my) for a, b in zip(x, y)) / sxx if sxx > 0 else float("nan")


def correlation(x, y):
    sx, sy = statistics.pstdev(x), statistics.pstdev(y)
    return slope(x, y) * sx / sy if sx > 0 and sy > 0 else float("nan")


def tracking(path):
    print(path)
    for task in load(path):
        cube = TARGET.get(task["task"])
        rows = [(tcp, [tcp[i] - d[i] for i in range(2)], step)
                for _, tcp, d, step in closings(task, cube)] if cube else []
        if len(rows) < 3:
            continue
        line = f"  {task['task']:<34} closings {len(rows):3d}"
        for axis, name in ((0, "x"), (1, "y")):
            t = [r[0][axis] for r in rows]
            c = [r[1][axis] for r in rows]
            line += (f" | {name}: slope {slope(c, t):5.2f}, sd cube {100 * statistics.pstdev(c):.1f}"
                     f" / TCP {100 * statistics.pstdev(t):.1f} cm")
        line += f" | corr(TCP x, step) {correlation([r[2] for r in rows], [r[0][0] for r in rows]):5.2f}"
        print(line)


def signed_cm(values):
    """The median in cm with its sign, or "-" for no values (a median of none is no number)."""
    return f"{median_cm(values):+.1f}" if values else "-"


def signed(path):
    print(path)
    for task in load(path):
        cube = TARGET.get(task["task"])
        if cube is None:
            continue
        rows = list(closings(task, cube))
        missed = [d for ep, _, d, _ in rows if ep["cubes"][cube]["max_z"] <= LIFTED_Z]
        mean_dx = 100 * statistics.fmean([d[0] for _, _, d, _ in rows]) if rows else float("nan")
        line = (f"  {task['task']:<34} success {100 * task['success_rate']:3.0f} | closings {len(rows):2d}, mean dx "
                f"{mean_dx:+.1f} cm | never lifted {len(missed):2d}, "
                f"closing beyond the cube {sum(d[0] > 0 for d in missed):2d}, median dx "
                f"{signed_cm([d[0] for d in missed])} dy {signed_cm([d[1] for d in missed])} cm")
        dest = DESTINATION.get(task["task"])
        if dest:
            ends = [[ep["end"][cube][i] - ep["end"][dest][i] for i in range(3)] for ep in task["episodes"]
                    if not ep["success"] and ep["cubes"][cube]["max_z"] > LIFTED_Z]
            line += f" | lifted and failed {len(ends):2d}"
            if ends:  # no medians of an empty set
                line += (f": the cube ends at dx {signed_cm([e[0] for e in ends])}"
                         f" dy {signed_cm([e[1] for e in ends])} dz {signed_cm([e[2] for e in ends])} cm from the "
                         f"{dest}, beyond it in x {sum(e[0] > 0 for e in ends)}")
        print(line)


def main(args):
    paths = [a for a in args if a not in ("--tracking", "--signed")]
    if not paths:
        sys.exit(__doc__)
    if "--tracking" in args and "--signed" in args:
        sys.exit("grasp_misses.py: --tracking and --signed are two reports; pass one of them")
    if "--tracking" in args or "--signed" in args:
        for path in paths:
            (tracking if "--tracking" in args else signed)(path)
        return
    for path in paths:
        tasks = load(path)
        missed, lifted, x_larger = [], [], 0
        for task in tasks:
            cube = TARGET.get(task["task"])
            if cube is None:
                continue
            for ep, _, d, _ in closings(task, cube):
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
