#!/usr/bin/env bash
# The whole test suite: installs missing Debian packages, builds and runs the unit tests (and
# the simulator tests, the pipeline smoke test, the install-consumer test and, when pybind11 and
# NumPy are there, the Python module with its pytest suite and examples) in build/test,
# then builds and runs the unit tests again under AddressSanitizer + UndefinedBehaviorSanitizer
# in build/sanitize. build/test compiles at -O1 (with NDEBUG, like Release): it checks the same
# code at about half the compile time of -O3 on 2 cores; build/release (scripts/main.sh) stays
# the optimized tree that the examples and benchmarks run from.
# Benchmarks are not built here (they hold performance targets, not correctness, and their
# compile time would double the suite's): scripts/bench.sh builds and runs them.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/deps.sh python3-mypy  # mypy: the Python stubs test
launcher=()
command -v ccache >/dev/null && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
jobs=${LVLA_JOBS:-2}

echo "== build (-O1) and tests"
cmake -S . -B build/test -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_FLAGS_RELEASE="-O1 -DNDEBUG" \
  -DLVLA_BUILD_TESTS=ON -DLVLA_BUILD_EXAMPLES=ON -DLVLA_BUILD_BENCHMARKS=OFF "${launcher[@]}" >/dev/null
cmake --build build/test -j"$jobs"
echo "== built in ${SECONDS} s; running the tests"
(cd build/test && ctest --output-on-failure -j"$jobs")
echo "== tests passed at ${SECONDS} s"

echo "== AddressSanitizer + UndefinedBehaviorSanitizer build of the unit tests"
# -O1 with line tables only: several times faster to compile than RelWithDebInfo, and reports
# still name file and line. Clang when present: it compiles the instrumented Eigen code in about
# 60 % of GCC's time (GCC's UBSan instrumentation is the slow part), and the suite then covers
# both compilers.
san_cxx=()
command -v clang++ >/dev/null && san_cxx=(-DCMAKE_CXX_COMPILER=clang++)
cmake -S . -B build/sanitize "${san_cxx[@]}" -DCMAKE_BUILD_TYPE=Sanitize -DCMAKE_CXX_FLAGS_SANITIZE="-O1 -g1" -DLVLA_SANITIZE=ON \
  -DLVLA_BUILD_TESTS=ON -DLVLA_BUILD_EXAMPLES=OFF -DLVLA_BUILD_BENCHMARKS=OFF \
  -DLVLA_BUILD_SIM=OFF -DLVLA_BUILD_PYTHON=OFF "${launcher[@]}" >/dev/null
cmake --build build/sanitize -j"$jobs" --target lvla_tests lvla_fuzz_corpus
export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1:halt_on_error=1
export LSAN_OPTIONS=suppressions=$PWD/tests/support/lsan.supp  # libomp's thread pool, nothing of ours
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
echo "== built in ${SECONDS} s; running the tests under the sanitizers"
(cd build/sanitize && ctest --output-on-failure -j"$jobs")
echo "lvla: all tests passed (-O1 build and sanitizers) in ${SECONDS} s"
