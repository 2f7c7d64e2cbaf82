#!/usr/bin/env python3
"""lvla.lifelong.run_stream is lvla_lifelong without its files: the same tiny stream run by both
gives byte-identical final policies and the same accuracy matrices.
Usage: stream_matches_cli.py LVLA_LIFELONG BACKBONE WORK_DIR"""
import filecmp
import json
import math
import pathlib
import shutil
import subprocess
import sys

import lvla

cli, backbone, work = sys.argv[1], sys.argv[2], pathlib.Path(sys.argv[3])
shutil.rmtree(work, ignore_errors=True)
methods = ["lifelong_vla", "er"]
subprocess.run([cli, "--preset", "tiny", "--tasks", "2", "--methods", ",".join(methods), "--backbone", backbone,
                "--out", str(work / "cli")], check=True, stdout=subprocess.DEVNULL)
runs = lvla.lifelong.run_stream(methods, preset="tiny", tasks=2, backbone=backbone, policy_dir=str(work / "python"))
for run in runs:
    m = run["method"]
    record = json.loads((work / "cli" / "runs" / f"{m}_seed0" / "run.json").read_text())
    cli_acc = [[math.nan if v is None else v for v in row] for row in record["accuracy"]]
    assert [[repr(v) for v in row] for row in cli_acc] == [[repr(v) for v in row] for row in run["accuracy"].tolist()], m
    for key in ("gate_alpha", "gate_train_alpha"):  # the gate's figures, per stage
        cli_rows = [[math.nan if v is None else v for v in row] for row in record.get(key, [])]
        assert [[repr(v) for v in row] for row in cli_rows] == [[repr(v) for v in row] for row in run[key]], (m, key)
    same = filecmp.cmp(work / "cli" / "runs" / f"{m}_seed0" / "final_policy.safetensors", run["policy_path"], shallow=False)
    assert same, f"{m}: the final policies differ"
    lvla.Policy(run["policy_path"])  # and it loads
print(f"stream_matches_cli: {', '.join(methods)}: the same accuracy matrices and byte-identical final policies")
