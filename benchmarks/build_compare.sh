#!/usr/bin/env bash
# Two builds of lvla_lifelong on the same streams, alternating REPS times (default 1) in one
# script: prints each run's training seconds per task (run.json's train_seconds), their medians
# over the repetitions, the ratio, and checks that the two builds' final policies are
# byte-identical (an optimisation must not change a single bit).
#   bash benchmarks/build_compare.sh OLD_BINARY NEW_BINARY [lvla_lifelong arguments...]
# e.g. a build of the previous commit against this one:
#   git worktree add /tmp/lvla_old HEAD~1 && cmake -S /tmp/lvla_old -B /tmp/lvla_old/build -DCMAKE_BUILD_TYPE=Release \
#     && cmake --build /tmp/lvla_old/build -j2 --target lvla_lifelong
#   bash benchmarks/build_compare.sh /tmp/lvla_old/build/bin/lvla_lifelong build/release/bin/lvla_lifelong \
#     --preset small --tasks 3 --methods lifelong_vla_raw_replay --adapt-prefix --backbone data/backbone.safetensors
# The arguments must not set --out (each run writes its own folder) or --resume.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 2 ]; then
  echo "usage: bash benchmarks/build_compare.sh OLD_BINARY NEW_BINARY [lvla_lifelong arguments...]" >&2
  exit 2
fi
old_bin=$1 new_bin=$2
shift 2
for b in "$old_bin" "$new_bin"; do
  [ -x "$b" ] || { echo "build_compare: '$b' is not an executable lvla_lifelong" >&2; exit 2; }
done
for a in "$@"; do
  case "$a" in --out|--out=*|--resume) echo "build_compare: do not pass $a" >&2; exit 2 ;; esac
done
reps=${REPS:-1}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
status=0
for r in $(seq 1 "$reps"); do
  for v in old new; do
    bin=$old_bin
    [ "$v" = new ] && bin=$new_bin
    "$bin" "$@" --out "$out/$v$r" >"$out/$v$r.log" 2>&1 || { tail -20 "$out/$v$r.log"; exit 1; }
    echo "repetition $r, $v build: done"
  done
  for f in "$out/old$r"/runs/*/final_policy.safetensors; do
    g="$out/new$r/runs/$(basename "$(dirname "$f")")/final_policy.safetensors"
    if cmp -s "$f" "$g"; then echo "  $(basename "$(dirname "$f")"): final policies byte-identical"
    else echo "  $(basename "$(dirname "$f")"): final policies DIFFER"; status=1; fi
  done
done
python3 - "$out" "$reps" <<'EOF'
import glob, json, os, statistics, sys
out, reps = sys.argv[1], int(sys.argv[2])
runs = sorted(os.path.basename(p) for p in glob.glob(os.path.join(out, "old1", "runs", "*")))
for run in runs:
    t = {v: [json.load(open(os.path.join(out, f"{v}{r}", "runs", run, "run.json")))["train_seconds"]
             for r in range(1, reps + 1)] for v in ("old", "new")}
    tasks = len(t["old"][0])
    med = {v: [statistics.median(rep[k] for rep in t[v]) for k in range(tasks)] for v in t}
    print(f"{run}: training seconds per task, median of {reps}")
    for k in range(tasks):
        print(f"  task {k + 1}: old {med['old'][k]:.1f}, new {med['new'][k]:.1f}, ratio {med['old'][k] / med['new'][k]:.2f}x")
    so, sn = sum(med["old"]), sum(med["new"])
    print(f"  all tasks: old {so:.1f} s, new {sn:.1f} s, ratio {so / sn:.2f}x")
EOF
exit $status
