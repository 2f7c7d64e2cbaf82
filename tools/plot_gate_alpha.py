#!/usr/bin/env python3
"""Heat maps of the dual LoRA gate's alpha: each task's mean alpha per adapted layer, one panel per
lvla_gate_probe report (e.g. a final policy on each suite), drawn with gnuplot.

    python3 tools/plot_gate_alpha.py --report single=docs/experiments/data/gate-probe/single_seed0.json \
        --report multi=docs/experiments/data/gate-probe/multi_seed0.json \
        --out docs/experiments/data/gate-probe/gate_alpha.png

Rows are the tasks in stream order (task 1 at the top), columns the adapted layers in the
policy's order (the report's gate_layers: decoder blocks, each q, k, v, o, mlp.up, mlp.gate,
mlp.down, then the action-time MLP); alpha 1 is the
long-term pathway alone, 0 the short-term one (eq. 4). The layer-averaged alpha of each task is
printed beside its row. Needs only the standard library and gnuplot (Debian: gnuplot-nox); the
data files and the gnuplot script are written next to the image (each atomically).
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile


def fail(msg):
    sys.exit(f"plot_gate_alpha: {msg}")


def load(label, path):
    try:
        with open(path) as f:
            rep = json.load(f)
    except (OSError, ValueError) as e:
        fail(f"cannot read the report '{path}': {e}")
    means = rep.get("gate_alpha_task_means")
    if not means:
        fail(f"'{path}' has no gate_alpha_task_means: run lvla_gate_probe on a dual-LoRA policy "
             "(a report from before this field must be made again)")
    tasks = rep.get("tasks", [])
    if len(tasks) != len(means) or not means[0] or any(len(r) != len(means[0]) for r in means):
        fail(f"'{path}': gate_alpha_task_means is not one non-empty row of equal length per task")
    return label, tasks, means, rep.get("gate_layers", [])


def write_atomic(path, text):
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp_")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)  # (mkstemp makes it private)
    os.replace(tmp, path)


def quoted(text):
    """A gnuplot single-quoted string."""
    return "'" + text.replace("'", "''") + "'"


def short(name, n=26):
    return name if len(name) <= n else name[: n - 3] + "..."


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--report", action="append", required=True, metavar="LABEL=PATH",
                    help="a panel: its title and an lvla_gate_probe report (repeat for several)")
    ap.add_argument("--out", required=True, help="PNG image to write")
    args = ap.parse_args()
    panels = []
    for r in args.report:
        if "=" not in r:
            fail(f"--report '{r}': expected LABEL=PATH")
        label, path = r.split("=", 1)
        panels.append(load(label, path))
    if not shutil.which("gnuplot"):
        fail("gnuplot not found (Debian: apt-get install gnuplot-nox)")
    # the script and its data sit beside the image and name each other relative to it, so the
    # script can be run again from there (gnuplot gate_alpha.gp)
    out_dir = os.path.dirname(os.path.abspath(args.out))
    stem = os.path.splitext(os.path.basename(args.out))[0]
    tmp_png = ".tmp_" + os.path.basename(args.out)
    gp = [f"set terminal png size {620 * len(panels)},480 noenhanced font ',10'",
          # `gnuplot <stem>.gp` in the image's folder draws it again; the tool writes to a
          # temporary name first (-e "out=...") and renames it into place
          f"if (!exists('out')) out = {quoted(os.path.basename(args.out))}",
          "set output out",
          f"set multiplot layout 1,{len(panels)}",
          "set cbrange [0:1]", "set palette defined (0 '#2166ac', 0.5 '#f7f7f7', 1 '#b2182b')",
          "set cblabel 'alpha (1: long-term pathway)'", "unset key", "set xlabel 'adapted layer'",
          "set lmargin 34", "set rmargin 12"]
    for k, (label, tasks, means, layers) in enumerate(panels):
        dat = f"{stem}_{k}.dat"
        rows = [" ".join(f"{v:.4f}" for v in row) for row in means]
        write_atomic(os.path.join(out_dir, dat), "# rows: tasks in stream order; columns: adapted layers "
                     f"({', '.join(layers) if layers else 'policy order'})\n" + "\n".join(rows) + "\n")
        n_t, n_l = len(means), len(means[0])
        ytics = ", ".join(f"{quoted(f'{i + 1} {short(t)} ({sum(means[i]) / n_l:.2f})')} {i}" for i, t in enumerate(tasks))
        # a decoder block adapts 7 linears (q, k, v, o, mlp up, gate, down)
        gp += [f"set title {quoted(label + ': mean alpha per task (row) and layer')}",
               f"set xrange [-0.5:{n_l - 0.5}]", f"set yrange [{n_t - 0.5}:-0.5]",
               f"set ytics ({ytics}) font ',8'", "set xtics 0,7 font ',8'",
               f"plot {quoted(dat)} matrix with image"]
    gp.append("unset multiplot")
    script = stem + ".gp"
    write_atomic(os.path.join(out_dir, script), "\n".join(gp) + "\n")
    res = subprocess.run(["gnuplot", "-e", f"out={quoted(tmp_png)}", script], cwd=out_dir, capture_output=True,
                         text=True)
    if res.returncode != 0:
        if os.path.exists(os.path.join(out_dir, tmp_png)):
            os.remove(os.path.join(out_dir, tmp_png))
        fail(f"gnuplot failed on {os.path.join(out_dir, script)}:\n{res.stderr}")
    os.replace(os.path.join(out_dir, tmp_png), args.out)  # the image appears whole or not at all
    print(f"plot_gate_alpha: wrote {args.out} ({len(panels)} panel(s)); data and script beside it")


if __name__ == "__main__":
    main()
