#!/usr/bin/env bash
# Runs the libFuzzer targets of tests/fuzz (every loader) under AddressSanitizer + UBSan.
# Usage: scripts/fuzz.sh [SECONDS_PER_TARGET (default 600)] [TARGET...]  (targets: safetensors
# params config checkpoint adapters replay tokenizer learner_state snapshot hdf5; default all).
# Each target starts from the committed corpus tests/fuzz/corpus/<target>/ (seeds and earlier
# findings) and grows a working corpus in build/fuzz/corpus/<target>/. A failing input is
# written to tests/fuzz/corpus/<target>/crash-* — commit it with the fix: the test suite
# (fuzz.replay) then replays it for good. A summary per target (executions, result) goes to
# build/fuzz/summary.txt. Needs clang-14 and libclang-rt-14-dev (installed when missing).
set -uo pipefail
cd "$(dirname "$0")/.."
secs=${1:-600}
shift || true
bash scripts/deps.sh
command -v clang++-14 >/dev/null || apt-get install -y -q clang-14 libclang-rt-14-dev >/dev/null
all=(safetensors params config checkpoint adapters replay tokenizer learner_state snapshot hdf5)
[ $# -gt 0 ] && targets=("$@") || targets=("${all[@]}")
launcher=()
command -v ccache >/dev/null && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
cmake -S . -B build/fuzz -DCMAKE_CXX_COMPILER=clang++-14 -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_FLAGS_RELEASE="-O1 -g1" \
  -DLVLA_BUILD_FUZZERS=ON -DLVLA_BUILD_TESTS=ON -DLVLA_BUILD_EXAMPLES=OFF -DLVLA_BUILD_APPS=OFF \
  -DLVLA_BUILD_BENCHMARKS=OFF -DLVLA_NATIVE=OFF "${launcher[@]}" >/dev/null || exit 1
cmake --build build/fuzz -j"${LVLA_JOBS:-2}" --target $(printf 'lvla_fuzz_%s ' "${targets[@]}") || exit 1
export ASAN_OPTIONS=detect_leaks=1:allocator_may_return_null=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
summary=build/fuzz/summary.txt
: > "$summary"
status=0
for t in "${targets[@]}"; do
  mkdir -p "build/fuzz/corpus/$t" "tests/fuzz/corpus/$t"
  echo "== $t: $secs s"
  log=build/fuzz/$t.log
  # libhdf5 1.10.8 leaks a metadata-cache block when H5Gopen2 fails on a corrupted object header
  # (docs/reliability.md): leak checks are off for the HDF5 target, every other check stays on
  # and it can grow without bound inside H5Lexists on a corrupted local heap: the HDF5 target runs
  # in fork mode past such out-of-memory ends (tests/fuzz/libhdf5_defects/)
  leaks=1 extra=()
  # and it has a use-after-free inside H5Aexists: the target goes on past crashes, each of which
  # is then classified by its stack (tests/fuzz/libhdf5_defects/README.md)
  [ "$t" = hdf5 ] && leaks=0 extra=(-fork=1 -ignore_ooms=1 -ignore_crashes=1)
  # -rss_limit_mb: a loader must refuse what it cannot hold, not allocate it (limits in docs/reliability.md)
  ASAN_OPTIONS=detect_leaks=$leaks:allocator_may_return_null=1 build/fuzz/tests/fuzz/lvla_fuzz_$t "build/fuzz/corpus/$t" "tests/fuzz/corpus/$t" -max_total_time="$secs" \
    -rss_limit_mb=2048 -max_len=65536 -timeout=20 -artifact_prefix="tests/fuzz/corpus/$t/" -print_final_stats=1 "${extra[@]}" \
    > "$log" 2>&1
  rc=$?
  runs=$(grep -m1 'stat::number_of_executed_units' "$log" | awk '{print $2}')
  if [ "$t" = hdf5 ]; then
    # fork mode: the executions are on its last progress line ("#N ..."); each crash input is
    # replayed alone and its sanitizer report's first frames say whose code failed
    runs=$(grep -o '^#[0-9]*' "$log" | tail -1 | tr -d '#')
    for c in tests/fuzz/corpus/hdf5/crash-*; do
      [ -e "$c" ] || continue
      where=lvla
      # (the report is captured first: with pipefail a crashing replay would fail the pipe)
      report=$(ASAN_OPTIONS=detect_leaks=0:allocator_may_return_null=1 timeout 60 build/fuzz/tests/fuzz/lvla_fuzz_hdf5 "$c" 2>&1)
      grep -A3 'ERROR: .*Sanitizer' <<< "$report" | grep -q 'libhdf5' && where=libhdf5
      echo "$t: crash input $c: the report's first frames are in $where" | tee -a "$summary"
      [ "$where" = lvla ] && rc=1
    done
  fi
  if [ $rc -eq 0 ] && [ "$t" = hdf5 ]; then
    line="$t: ${runs:-?} executions in $secs s, no crash in lvla's code or non-lvla exception (leak checks off; crashes inside libhdf5 listed above)"
  elif [ $rc -eq 0 ]; then
    line="$t: ${runs:-?} executions in $secs s, no crash, leak or non-lvla exception"
  else
    line="$t: FAILED after ${runs:-?} executions (exit $rc): see $log and tests/fuzz/corpus/$t/crash-*"
    status=1
  fi
  echo "$line" | tee -a "$summary"
done
exit $status
