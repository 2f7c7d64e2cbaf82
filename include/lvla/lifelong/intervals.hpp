// Intervals for closed-loop success rates: the Wilson score interval of one task's success
// count, and a bootstrap over seeds and episodes of a method's success rate (SR) or of the SR
// difference of two methods evaluated on the same episodes (paired).
//
// Outcomes are held per run seed, per task, per episode (1 = success). SR of one seed is the
// mean over tasks of each task's success fraction; over seeds it is the mean of the seeds' SR.
// The bootstrap resamples the seeds with replacement and, inside every drawn seed, each task's
// episodes with replacement (stratified by task, so every task keeps its weight in SR). For a
// paired difference the same draws index both methods' outcomes, so an episode's initial state,
// common to both, cancels out. The interval is the percentile interval of the resampled
// statistic; it says nothing beyond the seeds and episodes it was given.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "lvla/core/error.hpp"
#include "lvla/core/rng.hpp"

namespace lvla {

/// \brief An estimate with a two-sided interval [lo, hi] around it.
struct Interval {
  double estimate = 0;  ///< the statistic on the data given
  double lo = 0;        ///< lower end
  double hi = 0;        ///< upper end
  /// \brief True when 0 is outside [lo, hi] (a difference that the interval decides).
  bool excludes_zero() const { return lo > 0.0 || hi < 0.0; }
};

/// \brief Outcomes of closed-loop episodes: [seed][task][episode], 1 = success, 0 = failure.
using EpisodeOutcomes = std::vector<std::vector<std::vector<std::uint8_t>>>;

/// \brief The Wilson score interval of a success probability from `successes` of `n` trials at
/// normal quantile `z` (1.96: 95 %). Unlike the normal approximation it stays inside [0, 1]
/// and is not empty at 0 or n successes. estimate = successes / n.
inline Interval wilson_interval(long long successes, long long n, double z = 1.959963984540054) {
  LVLA_CHECK(n > 0, "wilson_interval: n must be > 0, got ", n);
  LVLA_CHECK(successes >= 0 && successes <= n, "wilson_interval: successes must be in [0, n = ", n, "], got ",
             successes);
  LVLA_CHECK(std::isfinite(z) && z > 0.0, "wilson_interval: z must be finite and > 0, got ", z);
  const double nn = static_cast<double>(n), p = static_cast<double>(successes) / nn, z2 = z * z;
  const double center = (p + z2 / (2.0 * nn)) / (1.0 + z2 / nn);
  const double half = z / (1.0 + z2 / nn) * std::sqrt(p * (1.0 - p) / nn + z2 / (4.0 * nn * nn));
  // at 0 or n successes the ends are exactly 0 or 1 (not a rounding away)
  return {p, successes == 0 ? 0.0 : std::max(0.0, center - half), successes == n ? 1.0 : std::min(1.0, center + half)};
}

namespace detail {

inline void check_outcomes(const EpisodeOutcomes& x, const char* who, const char* name) {
  LVLA_CHECK(!x.empty(), who, ": ", name, " has no seeds");
  for (std::size_t s = 0; s < x.size(); ++s) {
    LVLA_CHECK(!x[s].empty() && x[s].size() == x[0].size(), who, ": ", name, " seed ", s, " has ", x[s].size(),
               " tasks, seed 0 has ", x[0].size(), " (every seed needs the same tasks, at least one)");
    for (std::size_t t = 0; t < x[s].size(); ++t) {
      LVLA_CHECK(!x[s][t].empty(), who, ": ", name, " seed ", s, " task ", t, " has no episodes");
      for (std::uint8_t v : x[s][t])
        LVLA_CHECK(v <= 1, who, ": ", name, " seed ", s, " task ", t, " has an outcome ", int(v), " (0 or 1 only)");
    }
  }
}

// The bootstrap of the mean-over-seeds SR of `d` (per-episode values: an outcome, or the
// difference of two paired outcomes).
inline Interval bootstrap_mean_sr(const std::vector<std::vector<std::vector<double>>>& d, int resamples,
                                  std::uint64_t seed, double level) {
  auto sr_of = [&](std::size_t s, Rng* rng) {
    double sr = 0;
    for (const std::vector<double>& ep : d[s]) {
      double sum = 0;
      const std::size_t n = ep.size();
      if (rng == nullptr) {
        for (double v : ep) sum += v;
      } else {
        for (std::size_t k = 0; k < n; ++k) sum += ep[static_cast<std::size_t>(rng->uniform_int(n))];
      }
      sr += sum / static_cast<double>(n);
    }
    return sr / static_cast<double>(d[s].size());
  };
  const std::size_t seeds = d.size();
  double estimate = 0;
  for (std::size_t s = 0; s < seeds; ++s) estimate += sr_of(s, nullptr) / static_cast<double>(seeds);
  Rng rng(seed);
  std::vector<double> stats(static_cast<std::size_t>(resamples));
  for (double& st : stats) {
    double sum = 0;
    for (std::size_t k = 0; k < seeds; ++k) sum += sr_of(static_cast<std::size_t>(rng.uniform_int(seeds)), &rng);
    st = sum / static_cast<double>(seeds);
  }
  std::sort(stats.begin(), stats.end());
  // percentile ends by linear interpolation between order statistics
  auto quantile = [&](double q) {
    const double pos = q * static_cast<double>(stats.size() - 1);
    const std::size_t i = static_cast<std::size_t>(std::floor(pos));
    const double f = pos - static_cast<double>(i);
    return i + 1 < stats.size() ? stats[i] * (1.0 - f) + stats[i + 1] * f : stats[i];
  };
  const double tail = (1.0 - level) / 2.0;
  return {estimate, quantile(tail), quantile(1.0 - tail)};
}

inline void check_bootstrap_args(int resamples, double level, const char* who) {
  LVLA_CHECK(resamples >= 100, who, ": resamples must be >= 100 for a percentile interval, got ", resamples);
  LVLA_CHECK(level > 0.0 && level < 1.0, who, ": level must be in (0, 1), got ", level);
}

}  // namespace detail

/// \brief A method's SR (mean over seeds of the mean over tasks of each task's success
/// fraction) with a bootstrap interval over seeds and episodes (see the file comment).
/// Deterministic in `seed`. Throws lvla::Error on empty or ragged outcomes.
inline Interval bootstrap_sr(const EpisodeOutcomes& a, int resamples = 4000, std::uint64_t seed = 0,
                             double level = 0.95) {
  detail::check_bootstrap_args(resamples, level, "bootstrap_sr");
  detail::check_outcomes(a, "bootstrap_sr", "the outcomes");
  std::vector<std::vector<std::vector<double>>> d(a.size());
  for (std::size_t s = 0; s < a.size(); ++s)
    for (const auto& ep : a[s]) d[s].emplace_back(ep.begin(), ep.end());
  return detail::bootstrap_mean_sr(d, resamples, seed, level);
}

/// \brief SR(a) - SR(b) for two methods evaluated on the same seeds, tasks and episodes (the
/// same index is the same initial state), with the paired bootstrap interval over seeds and
/// episodes. Throws lvla::Error unless a and b have the same shape.
inline Interval paired_bootstrap_sr_difference(const EpisodeOutcomes& a, const EpisodeOutcomes& b,
                                               int resamples = 4000, std::uint64_t seed = 0, double level = 0.95) {
  const char* who = "paired_bootstrap_sr_difference";
  detail::check_bootstrap_args(resamples, level, who);
  detail::check_outcomes(a, who, "the first method's outcomes");
  detail::check_outcomes(b, who, "the second method's outcomes");
  LVLA_CHECK(a.size() == b.size() && a[0].size() == b[0].size(), who, ": the methods have ", a.size(), " and ",
             b.size(), " seeds of ", a[0].size(), " and ", b[0].size(), " tasks; a paired difference needs the same");
  std::vector<std::vector<std::vector<double>>> d(a.size());
  for (std::size_t s = 0; s < a.size(); ++s)
    for (std::size_t t = 0; t < a[s].size(); ++t) {
      LVLA_CHECK(a[s][t].size() == b[s][t].size(), who, ": seed ", s, " task ", t, " has ", a[s][t].size(), " and ",
                 b[s][t].size(), " episodes; a paired difference needs the same episodes");
      std::vector<double> diff(a[s][t].size());
      for (std::size_t e = 0; e < diff.size(); ++e) diff[e] = double(a[s][t][e]) - double(b[s][t][e]);
      d[s].push_back(std::move(diff));
    }
  return detail::bootstrap_mean_sr(d, resamples, seed, level);
}

}  // namespace lvla
