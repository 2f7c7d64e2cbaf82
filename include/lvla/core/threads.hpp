// The number of threads lvla's kernels may use, and the fixed split that keeps results equal
// for any thread count.
//
// Threads come from OpenMP when the code is compiled with it (the CMake target lvla::lvla links
// OpenMP when CMake finds it); without OpenMP everything runs on the calling thread and
// set_num_threads only records the value. Parallel work is split so that no floating-point sum
// changes order with the thread count: a matrix product splits the rows of its result, whose
// bits do not depend on the other rows (gemm_row_group), so a run gives the same bits on 1 or
// N threads (tested).
#pragma once

#ifdef _OPENMP
#include <omp.h>
#endif

#include <algorithm>
#include <atomic>

#include "lvla/core/error.hpp"

namespace lvla {

namespace detail {
inline std::atomic<int>& thread_setting() {
  static std::atomic<int> n{1};
  return n;
}
/// Products below this many FLOPs stay on the calling thread (a tuning value, not a result:
/// tests lower it to 0 so that tiny models split too).
inline std::atomic<double>& parallel_min_flops() {
  static std::atomic<double> f{5e5};
  return f;
}
}  // namespace detail

/// \brief Sets how many threads each lvla call may use (1 to 256; default 1). Results do not
/// depend on it. Process-wide: every thread that calls lvla (e.g. several runs side by side)
/// uses up to n threads of its own.
/// \throws lvla::Error outside [1, 256].
inline void set_num_threads(int n) {
  LVLA_CHECK(n >= 1 && n <= 256, "set_num_threads: expected 1 to 256 threads, got ", n);
  detail::thread_setting().store(n, std::memory_order_relaxed);
}

/// \brief The threads each lvla call may use (set_num_threads; 1 without OpenMP support).
inline int num_threads() {
#ifdef _OPENMP
  return detail::thread_setting().load(std::memory_order_relaxed);
#else
  return 1;
#endif
}

/// \brief The thread running this iteration of a split loop (0 outside one, or without OpenMP).
inline int thread_index() {
#ifdef _OPENMP
  return omp_get_thread_num();
#else
  return 0;
#endif
}

/// \brief Threads for a loop of `items` independent items costing `flops` in all: 1 when
/// threads are off, the items are fewer than 2 or the work is below detail::parallel_min_flops().
inline int loop_threads(long long items, double flops) {
  const int t = num_threads();
  if (t <= 1 || items < 2 || flops < detail::parallel_min_flops().load(std::memory_order_relaxed)) return 1;
  return static_cast<int>(std::min<long long>(t, items));
}

/// \brief Whether this build runs lvla's kernels on several threads (compiled with OpenMP).
inline constexpr bool threads_supported() {
#ifdef _OPENMP
  return true;
#else
  return false;
#endif
}

}  // namespace lvla
