#!/usr/bin/env bash
# Wall time of a whole lifelong stream of one method, the way it ran before batched evaluation
# and threads (one thread, episodes one after another: --threads 1 --eval-batch 1) against the
# defaults (both cores, every evaluation's episodes in one lock-step pool of --eval-batch 16),
# alternating REPS times (default 1) in one script; prints each wall time, the medians, the
# ratio, and checks that the two accuracy matrices are identical.
#   METHOD (default lifelong_vla), PRESET (small), TASKS (0: all 10), REPS (1), BUILD_DIR (build/release)
set -euo pipefail
cd "$(dirname "$0")/.."
method=${METHOD:-lifelong_vla}
preset=${PRESET:-small}
tasks=${TASKS:-0}
reps=${REPS:-1}
build=${BUILD_DIR:-build/release}
bash scripts/deps.sh python3
launcher=()
command -v ccache >/dev/null && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=Release "${launcher[@]}" >/dev/null
cmake --build "$build" -j2 --target lvla_lifelong >/dev/null
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
bin="$build/bin/lvla_lifelong"
common=(--preset "$preset" --methods "$method" --tasks "$tasks" --backbone data/backbone.safetensors)
declare -a t_old t_new
for r in $(seq 1 "$reps"); do
  for mode in old new; do
    rm -rf "$out/$mode"
    extra=()
    [ "$mode" = old ] && extra=(--threads 1 --eval-batch 1)
    start=$(date +%s.%N)
    env -u OMP_NUM_THREADS "$bin" "${common[@]}" "${extra[@]}" --out "$out/$mode" >"$out/$mode.log" 2>&1 ||
      { cat "$out/$mode.log"; exit 1; }
    end=$(date +%s.%N)
    s=$(python3 -c "print(f'{$end - $start:.1f}')")
    echo "repetition $r, $mode: $s s"
    if [ "$mode" = old ]; then t_old+=("$s"); else t_new+=("$s"); fi
  done
  python3 - "$out/old/runs/${method}_seed0/run.json" "$out/new/runs/${method}_seed0/run.json" <<'EOF'
import json, sys
a, b = (json.load(open(p))["accuracy"] for p in sys.argv[1:])
print("  accuracy matrices identical:", "yes" if a == b else "NO")
sys.exit(0 if a == b else 1)
EOF
done
python3 - "${t_old[*]}" "${t_new[*]}" <<'EOF'
import statistics, sys
old = [float(x) for x in sys.argv[1].split()]
new = [float(x) for x in sys.argv[2].split()]
mo, mn = statistics.median(old), statistics.median(new)
print(f"stream wall time, median of {len(old)}: one thread, sequential evaluation {mo:.1f} s; "
      f"defaults {mn:.1f} s; ratio {mo / mn:.2f}x (target >= 2.5x) -> {'met' if mo / mn >= 2.5 else 'MISSED'}")
EOF
