#!/usr/bin/env bash
# Crash consistency of lvla_lifelong --resume (docs/checkpoints.md, docs/reliability.md): a tiny
# two-task stream is killed at every one of its durable writes in turn (LVLA_FAULT_AT_WRITE=N,
# the library's fault hook), or has chosen writes fail with ENOSPC (a full disk), and each time
# `--resume` must finish it with the final weights, the optimizer state and the results of the
# uninterrupted run, byte for byte, and no temporary left behind.
# Usage: crash_resume.sh BIN_DIR WORK_DIR [CHECK...]  (no CHECK: all, in order; later checks use earlier outputs).
set -u
BIN=$1; W=$2; shift 2
RUN=(--preset tiny --tasks 2 --methods lifelong_vla --steps 4 --demos 1 --eval-episodes 1)
R=runs/lifelong_vla_seed0

stream() { "$BIN/lvla_lifelong" "${RUN[@]}" --backbone "$W/backbone.safetensors" "$@"; }

# run.json without the wall-clock fields (the only ones that differ between two equal runs)
record() { sed -e '/"train_seconds": \[/,/\]/d' -e '/"eval_seconds": \[/,/\]/d' "$1/$R/run.json"; }

# the results of OUT are those of the uninterrupted run, and no temporary is left
same_as_reference() {
  local out=$1
  cmp "$W/ref/$R/final_policy.safetensors" "$out/$R/final_policy.safetensors" &&
  cmp "$W/ref/$R/state/task-0002/optimizer.safetensors" "$out/$R/state/task-0002/optimizer.safetensors" &&
  cmp "$W/ref/$R/state/task-0002/replay.safetensors" "$out/$R/state/task-0002/replay.safetensors" &&
  diff <(record "$W/ref") <(record "$out") &&
  cmp "$W/ref/results.csv" "$out/results.csv" &&
  test -z "$(find "$out" -name '.*.tmp-*' -o -name '.*.staging-*' -o -name '.*.old-*')"
}

# the reference: an uninterrupted stream into a folder that does not exist yet, its writes counted
reference() {
  "$BIN/lvla_pretrain" --demos 1 --steps 2 --batch 2 --eval-episodes 0 --out "$W/backbone.safetensors" &&
  LVLA_FAULT_LOG="$W/writes.log" stream --out "$W/ref" > "$W/ref.log" &&
  test "$(wc -l < "$W/writes.log")" -ge 20 &&
  grep -q 'state/task-0002$' "$W/writes.log" && test -f "$W/ref/$R/state/task-0002/manifest.json" &&
  test -f "$W/ref/$R/state/task-0001/manifest.json"  # the newest two snapshots are kept: the fallback
}

# killed at the N-th durable write, for every N: --resume completes the same run
killed_at_every_write() {
  local n total
  total=$(wc -l < "$W/writes.log")
  for n in $(seq 1 "$total"); do
    rm -rf "$W/kill"
    LVLA_FAULT_AT_WRITE=$n stream --out "$W/kill" > "$W/kill_$n.log" 2>&1
    local rc=$?
    [ "$rc" -eq 75 ] || { echo "write $n: the injected kill exited with $rc, expected 75"; return 1; }
    stream --out "$W/kill" --resume > "$W/resume_$n.log" 2>&1 || { echo "write $n: --resume failed"; tail -5 "$W/resume_$n.log"; return 1; }
    same_as_reference "$W/kill" || { echo "write $n ($(sed -n "${n}p" "$W/writes.log")): the resumed run differs"; return 1; }
    echo "write $n of $total: killed, resumed, identical"
  done
}

# a full disk at chosen writes (inside a snapshot, its publication, run.json, the final policy, a
# table): a clean lvla::Error and a non-zero exit, then --resume completes the same run
full_disk() {
  local n
  for pat in 'task-0001.staging.*/optimizer' 'state/task-0001$' 'seed0/run.json' 'task-0002.staging.*/replay' \
             'final_policy' 'summary.json'; do
    n=$(grep -m1 "$pat" "$W/writes.log" | cut -d' ' -f1)
    [ -n "$n" ] || { echo "no write matches $pat"; return 1; }
    rm -rf "$W/full"
    LVLA_FAULT_AT_WRITE=$n:enospc stream --out "$W/full" > "$W/full_$n.log" 2>&1
    local rc=$?
    [ "$rc" -eq 2 ] || { echo "write $n ($pat): exit $rc on a full disk, expected 2"; return 1; }
    grep -q 'No space left on device' "$W/full_$n.log" || { echo "write $n: no ENOSPC message"; return 1; }
    stream --out "$W/full" --resume > "$W/full_resume_$n.log" 2>&1 || { echo "write $n: --resume failed"; return 1; }
    same_as_reference "$W/full" || { echo "write $n ($pat): the resumed run differs"; return 1; }
    echo "full disk at write $n ($pat): clean error, resumed, identical"
  done
}

# a damaged newest snapshot is skipped with a note: the stream goes on from the one before
damaged_snapshot_falls_back() {
  rm -rf "$W/torn" && cp -r "$W/ref" "$W/torn" || return 1
  # the run as it stood after task 2's snapshot, before its final policy and run.json
  rm "$W/torn/$R/final_policy.safetensors" &&
  printf 'x' | dd of="$W/torn/$R/state/task-0002/policy.safetensors" bs=1 seek=100 conv=notrunc status=none &&
  stream --out "$W/torn" --resume > "$W/torn.log" 2>&1 &&
  grep -q 'skipping snapshot .*task-0002: .*policy.safetensors.* is damaged' "$W/torn.log" &&
  grep -q 'resuming after task 1/2' "$W/torn.log" &&
  same_as_reference "$W/torn"
}

# run records that lie are refused with the field named, never a crash
bad_run_records() {
  local v
  for v in -3 99 1.5 '"two"'; do
    rm -rf "$W/bad" && mkdir -p "$W/bad/$R" &&
    sed "s/\"completed_tasks\": [0-9]*/\"completed_tasks\": $v/" "$W/ref/$R/run.json" > "$W/bad/$R/run.json" || return 1
    stream --out "$W/bad" --resume > "$W/bad.log" 2>&1
    local rc=$?
    [ "$rc" -eq 2 ] && grep -q "completed_tasks must be an integer in \[0, 2\]" "$W/bad.log" ||
      { echo "completed_tasks $v: exit $rc"; cat "$W/bad.log"; return 1; }
  done
}

# --out that cannot be a results folder
bad_out_folders() {
  printf 'x' > "$W/a_file" &&
  { ! stream --out "$W/a_file" > "$W/out_file.log" 2>&1; } && grep -q "is a file, not a folder" "$W/out_file.log" &&
  { ! stream --out "" > "$W/out_empty.log" 2>&1; } && grep -q "must not be empty" "$W/out_empty.log" || return 1
  if [ "$(id -u)" != 0 ]; then  # (root may write anywhere: nothing to check there)
    mkdir -p "$W/ro" && chmod 555 "$W/ro" &&
    { ! stream --out "$W/ro" > "$W/out_ro.log" 2>&1; } && grep -q "is not writable" "$W/out_ro.log"
  fi
}

# command-line values that once wrapped, were clamped or were silently ignored are refused
bad_options() {
  { ! "$BIN/lvla_lifelong" --seeds -1 --out "$W/opt" > "$W/opt.log" 2>&1; } && grep -q -- "--seeds" "$W/opt.log" &&
  { ! "$BIN/lvla_lifelong" --seeds 3 3 --preset tiny --out "$W/opt" > "$W/opt.log" 2>&1; } && grep -q "give each seed once" "$W/opt.log" &&
  { ! "$BIN/lvla_lifelong" --demos 0 --out "$W/opt" > "$W/opt.log" 2>&1; } && grep -q -- "--demos" "$W/opt.log" &&
  { ! "$BIN/lvla_lifelong" --eval-episodes 0 --out "$W/opt" > "$W/opt.log" 2>&1; } && grep -q -- "--eval-episodes" "$W/opt.log" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 99 --methods sft --backbone "$W/backbone.safetensors" --out "$W/opt" > "$W/opt.log" 2>&1; } && grep -q -- "--tasks 99: the suite has 10 tasks" "$W/opt.log" &&
  { ! "$BIN/lvla_pretrain" --seed -1 --out "$W/opt/b.safetensors" > "$W/opt.log" 2>&1; } && grep -q -- "--seed" "$W/opt.log" &&
  { ! "$BIN/lvla_pretrain" --lr nan --out "$W/opt/b.safetensors" > "$W/opt.log" 2>&1; } && grep -q -- "--lr" "$W/opt.log" &&
  { ! "$BIN/lvla_pretrain" --batch 0 --out "$W/opt/b.safetensors" > "$W/opt.log" 2>&1; } && grep -q -- "--batch" "$W/opt.log" &&
  { ! "$BIN/lvla_pretrain" --steps 5000000000 --out "$W/opt/b.safetensors" > "$W/opt.log" 2>&1; } && grep -q -- "--steps" "$W/opt.log" &&
  { ! "$BIN/lvla_pretrain" --replan 99 --demos 1 --steps 1 --eval-episodes 0 --out "$W/opt/b.safetensors" > "$W/opt.log" 2>&1; } &&
  grep -q -- "--replan 99 is more than" "$W/opt.log" && [ ! -e "$W/opt/b.safetensors" ]
}

checks=(reference killed_at_every_write full_disk damaged_snapshot_falls_back bad_run_records bad_out_folders bad_options)
[ $# -gt 0 ] && checks=("$@")
source "$(dirname "$0")/check_runner.sh"
run_checks "$W" "${checks[@]}"
