// Lifelong-learning metrics from the accuracy matrix a[t][i] (success rate on task i after training
// through task t): the LifelongVLA paper's SR, FOR_i and ACC_t (section 5, "Experimental settings
// and metrics") and LIBERO's FWT, NBT and AUC (Liu et al. 2023, section 5), with aggregation over
// runs. JSON / CSV export is lvla/io/metrics_io.hpp.
//
// Indices are 0-based: with T tasks the paper's a_{T,i} is a[T-1][i-1]. An entry that was not
// evaluated is NaN. This header evaluates nothing: it only turns success rates into metrics.
// See docs/metrics.md for the definitions, the sources and the single-checkpoint simplification.
#pragma once

#include <cmath>
#include <cstdio>
#include <limits>
#include <string>
#include <vector>

#include "lvla/core/error.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief The T x T accuracy matrix a[t][i]: success rate in [0, 1] on task i after training
/// through task t; NaN = not evaluated.
///
/// The metrics read the lower triangle (i <= t). Entries above the diagonal (a task evaluated
/// before it was trained on: zero-shot) may be stored and are exported, but no metric uses them.
class AccuracyMatrix {
 public:
  /// \brief A T x T matrix with every entry NaN (not evaluated); T > 0.
  explicit AccuracyMatrix(Index num_tasks) {
    LVLA_CHECK(num_tasks > 0, "AccuracyMatrix: num_tasks must be > 0, got ", num_tasks);
    values_ = Mat<double>::Constant(num_tasks, num_tasks, std::numeric_limits<double>::quiet_NaN());
  }

  /// \brief From a (T, T) matrix; throws unless it is square, non-empty and every entry is NaN
  /// or in [0, 1].
  explicit AccuracyMatrix(const Mat<double>& values) {
    LVLA_CHECK(values.rows() > 0, "AccuracyMatrix: the matrix must not be empty");
    LVLA_CHECK(values.rows() == values.cols(), "AccuracyMatrix: the matrix must be square (T, T), got (",
               values.rows(), ", ", values.cols(), ")");
    for (Index t = 0; t < values.rows(); ++t)
      for (Index i = 0; i < values.cols(); ++i) check_value(t, i, values(t, i));
    values_ = values;
  }

  /// \brief From rows: rows[t][i] = a[t][i]; every row must have T = rows.size() entries.
  static AccuracyMatrix from_rows(const std::vector<std::vector<double>>& rows) {
    LVLA_CHECK(!rows.empty(), "AccuracyMatrix::from_rows: no rows");
    const Index T = static_cast<Index>(rows.size());
    Mat<double> m(T, T);
    for (Index t = 0; t < T; ++t) {
      LVLA_CHECK(static_cast<Index>(rows[static_cast<std::size_t>(t)].size()) == T,
                 "AccuracyMatrix::from_rows: the matrix must be square: row ", t, " has ",
                 rows[static_cast<std::size_t>(t)].size(), " entries, expected ", T);
      for (Index i = 0; i < T; ++i) m(t, i) = rows[static_cast<std::size_t>(t)][static_cast<std::size_t>(i)];
    }
    return AccuracyMatrix(m);
  }

  /// \brief T.
  Index num_tasks() const { return values_.rows(); }
  /// \brief a[t][i] (NaN when not evaluated).
  double at(Index t, Index i) const {
    check_index("AccuracyMatrix::at", t, i);
    return values_(t, i);
  }
  /// \brief Records a[t][i] = value (NaN clears it); value must be NaN or in [0, 1].
  void set(Index t, Index i, double value) {
    check_index("AccuracyMatrix::set", t, i);
    check_value(t, i, value);
    values_(t, i) = value;
  }
  /// \brief Whether a[t][i] was evaluated (is not NaN).
  bool evaluated(Index t, Index i) const { return !std::isnan(at(t, i)); }
  /// \brief All entries, (T, T), NaN = not evaluated.
  const Mat<double>& values() const { return values_; }

  /// \brief Throws unless every entry the metrics require is present: the diagonal a[t][t]
  /// (each task evaluated right after its own training) and the final row a[T-1][i].
  void check_complete() const {
    const Index T = num_tasks();
    for (Index t = 0; t < T; ++t)
      LVLA_CHECK(!std::isnan(values_(t, t)), "accuracy matrix: diagonal entry a[", t, "][", t,
                 "] is missing (task ", t, " was not evaluated after its own training stage)");
    for (Index i = 0; i < T; ++i)
      LVLA_CHECK(!std::isnan(values_(T - 1, i)), "accuracy matrix: final-row entry a[", T - 1, "][", i,
                 "] is missing (SR needs every task evaluated after the last stage)");
  }

 private:
  void check_index(const char* what, Index t, Index i) const {
    LVLA_CHECK(t >= 0 && t < num_tasks() && i >= 0 && i < num_tasks(), what, ": index (", t, ", ", i,
               ") out of range for ", num_tasks(), " tasks");
  }
  static void check_value(Index t, Index i, double v) {
    LVLA_CHECK(std::isnan(v) || (v >= 0.0 && v <= 1.0), "accuracy matrix: a[", t, "][", i,
               "] must be a success rate in [0, 1] or NaN (not evaluated), got ", v);
  }

  Mat<double> values_;  // (T, T)
};

/// \brief Every metric of one run. Success rates are fractions in [0, 1] (the papers print %).
/// A value that cannot be computed from the evaluated entries is NaN (null in JSON).
struct MetricsReport {
  Index num_tasks = 0;                ///< T
  Mat<double> accuracy;               ///< (T, T) a[t][i], NaN = not evaluated
  std::vector<double> final_success;  ///< (T) a[T-1][i]
  double sr = 0.0;                    ///< SR = mean_i a[T-1][i]
  std::vector<double> forgetting;     ///< (T-1) FOR_i = max_{l in [i, T-2]} a[l][i] - a[T-1][i]
  double avg_forgetting = 0.0;        ///< FOR = mean_i FOR_i over the T-1 old tasks; NaN if T = 1
  std::vector<double> acc;            ///< (T) ACC_t = mean_{i<=t} a[t][i]; NaN if row t incomplete
  double avg_acc = 0.0;               ///< mean of the defined ACC_t
  std::vector<double> fwt;            ///< (T) LIBERO FWT_k
  double avg_fwt = 0.0;               ///< FWT = mean_k FWT_k
  std::vector<double> nbt;            ///< (T-1) LIBERO NBT_k = mean_{tau>k} (a[k][k] - a[tau][k])
  double avg_nbt = 0.0;               ///< NBT = mean over the T-1 tasks with a later stage; NaN if T = 1
  std::vector<double> auc;            ///< (T) LIBERO AUC_k = (FWT_k + sum_{tau>k} a[tau][k]) / (1 + #tau)
  double avg_auc = 0.0;               ///< AUC = mean_k AUC_k
  bool fwt_from_curves = false;       ///< FWT_k from per-epoch curves (true) or FWT_k = a[k][k]
};

namespace detail {

inline double nan_value() { return std::numeric_limits<double>::quiet_NaN(); }

/// Mean of the non-NaN values; NaN when there is none.
inline double mean_defined(const std::vector<double>& v) {
  double sum = 0.0;
  std::size_t n = 0;
  for (double x : v)
    if (!std::isnan(x)) {
      sum += x;
      ++n;
    }
  return n == 0 ? nan_value() : sum / static_cast<double>(n);
}

/// LIBERO's FWT_k from one stage's learning curve: the success rates at the evaluated epochs,
/// frozen at the first maximum (the kept checkpoint), then averaged over all evaluations.
inline double libero_curve_fwt(const std::vector<double>& curve, Index k) {
  LVLA_CHECK(!curve.empty(), "compute_metrics: learning curve of task ", k, " is empty");
  std::size_t best = 0;
  for (std::size_t e = 0; e < curve.size(); ++e) {
    LVLA_CHECK(curve[e] >= 0.0 && curve[e] <= 1.0, "compute_metrics: learning curve of task ", k,
               ", evaluation ", e, " must be a success rate in [0, 1], got ", curve[e]);
    if (curve[e] > curve[best]) best = e;
  }
  double sum = 0.0;
  for (std::size_t e = 0; e < curve.size(); ++e) sum += e < best ? curve[e] : curve[best];
  return sum / static_cast<double>(curve.size());
}

}  // namespace detail

/// \brief All metrics of one run from its accuracy matrix.
///
/// Requires the diagonal and the final row (lvla::Error otherwise, see check_complete). Other
/// lower-triangle entries may be missing: FOR_i takes the max over the evaluated a[l][i]
/// (a[i][i] is always there), NBT_k and AUC_k use the evaluated tau > k only (a[T-1][k] is always
/// there), and ACC_t is NaN for a stage whose row is incomplete.
/// \param curves  optional, LIBERO's per-epoch evaluation: curves[k] = success rates on task k at
///                the evaluated epochs of stage k (e = 0 first). Empty: the single-checkpoint
///                simplification FWT_k = a[k][k]. Otherwise exactly T non-empty curves.
inline MetricsReport compute_metrics(const AccuracyMatrix& a,
                                     const std::vector<std::vector<double>>& curves = {}) {
  a.check_complete();
  const Index T = a.num_tasks();
  LVLA_CHECK(curves.empty() || static_cast<Index>(curves.size()) == T, "compute_metrics: curves must be "
             "empty or hold one learning curve per task (", T, "), got ", curves.size());
  const Mat<double>& A = a.values();
  const double nan = detail::nan_value();
  MetricsReport r;
  r.num_tasks = T;
  r.accuracy = A;
  r.fwt_from_curves = !curves.empty();

  for (Index i = 0; i < T; ++i) r.final_success.push_back(A(T - 1, i));
  r.sr = detail::mean_defined(r.final_success);

  // FOR_i over the stages l = i .. T-2 after which task i was evaluated.
  for (Index i = 0; i + 1 < T; ++i) {
    double best = A(i, i);
    for (Index l = i + 1; l + 1 < T; ++l)
      if (!std::isnan(A(l, i))) best = std::fmax(best, A(l, i));
    r.forgetting.push_back(best - A(T - 1, i));
  }
  r.avg_forgetting = T > 1 ? detail::mean_defined(r.forgetting) : nan;

  for (Index t = 0; t < T; ++t) {
    double sum = 0.0;
    bool complete = true;
    for (Index i = 0; i <= t; ++i) {
      complete = complete && !std::isnan(A(t, i));
      sum += A(t, i);
    }
    r.acc.push_back(complete ? sum / static_cast<double>(t + 1) : nan);
  }
  r.avg_acc = detail::mean_defined(r.acc);

  for (Index k = 0; k < T; ++k) {
    const double fwt = curves.empty() ? A(k, k)
                                      : detail::libero_curve_fwt(curves[static_cast<std::size_t>(k)], k);
    r.fwt.push_back(fwt);
    double drop = 0.0, later = 0.0;
    Index n = 0;
    for (Index tau = k + 1; tau < T; ++tau) {
      if (std::isnan(A(tau, k))) continue;
      drop += A(k, k) - A(tau, k);
      later += A(tau, k);
      ++n;
    }
    if (k + 1 < T) r.nbt.push_back(drop / static_cast<double>(n));
    r.auc.push_back((fwt + later) / static_cast<double>(n + 1));
  }
  r.avg_fwt = detail::mean_defined(r.fwt);
  r.avg_nbt = T > 1 ? detail::mean_defined(r.nbt) : nan;
  r.avg_auc = detail::mean_defined(r.auc);
  return r;
}

/// \brief The metrics of a run evaluated once, after training on every task at once (the
/// paper's Joint upper bound, which reports its final success only): the final row a[T-1][i].
///
/// SR, the final success and ACC_T (= SR) are defined. FOR_i, ACC_t for t < T, FWT, NBT and AUC
/// need the earlier stages' rows, which such a run does not have: they are NaN, in vectors of the
/// usual sizes, so the report aggregates with compute_metrics' reports of other runs of the same
/// method. Other entries than the final row are ignored. Throws unless the final row is complete.
inline MetricsReport compute_final_metrics(const AccuracyMatrix& a) {
  const Index T = a.num_tasks();
  for (Index i = 0; i < T; ++i)
    LVLA_CHECK(a.evaluated(T - 1, i), "compute_final_metrics: final-row entry a[", T - 1, "][", i,
               "] is missing (SR needs every task evaluated after the training)");
  const double nan = detail::nan_value();
  MetricsReport r;
  r.num_tasks = T;
  r.accuracy = Mat<double>::Constant(T, T, nan);
  r.accuracy.row(T - 1) = a.values().row(T - 1);
  for (Index i = 0; i < T; ++i) r.final_success.push_back(a.at(T - 1, i));
  r.sr = detail::mean_defined(r.final_success);
  r.forgetting.assign(static_cast<std::size_t>(T - 1), nan);
  r.avg_forgetting = nan;
  r.acc.assign(static_cast<std::size_t>(T), nan);
  r.acc.back() = r.sr;
  r.avg_acc = r.sr;
  r.fwt.assign(static_cast<std::size_t>(T), nan);
  r.avg_fwt = nan;
  r.nbt.assign(static_cast<std::size_t>(T - 1), nan);
  r.avg_nbt = nan;
  r.auc.assign(static_cast<std::size_t>(T), nan);
  r.avg_auc = nan;
  return r;
}

/// \brief Mean and sample standard deviation (n - 1 denominator) of one metric over runs; runs
/// where the metric is NaN are left out (`count` says how many were used). stddev is NaN for
/// fewer than two runs, mean is NaN for none.
struct MeanStd {
  double mean = 0.0;
  double stddev = 0.0;
  std::size_t count = 0;
};

/// \brief Metrics over several runs (seeds, task orders): every scalar and every per-task entry.
struct MetricsSummary {
  std::size_t runs = 0;
  Index num_tasks = 0;
  MeanStd sr, avg_forgetting, avg_acc, avg_fwt, avg_nbt, avg_auc;
  std::vector<MeanStd> final_success;  ///< (T)
  std::vector<MeanStd> forgetting;     ///< (T-1)
  std::vector<MeanStd> acc;            ///< (T)
  std::vector<MeanStd> fwt;            ///< (T)
  std::vector<MeanStd> nbt;            ///< (T-1)
  std::vector<MeanStd> auc;            ///< (T)
};

namespace detail {

inline MeanStd mean_std(const std::vector<double>& values) {
  MeanStd m;
  double sum = 0.0;
  for (double v : values)
    if (!std::isnan(v)) {
      sum += v;
      ++m.count;
    }
  if (m.count == 0) {
    m.mean = m.stddev = nan_value();
    return m;
  }
  m.mean = sum / static_cast<double>(m.count);
  if (m.count < 2) {
    m.stddev = nan_value();
    return m;
  }
  double ss = 0.0;
  for (double v : values)
    if (!std::isnan(v)) ss += (v - m.mean) * (v - m.mean);
  m.stddev = std::sqrt(ss / static_cast<double>(m.count - 1));
  return m;
}

template <class Get>
std::vector<MeanStd> mean_std_per_task(const std::vector<MetricsReport>& runs, std::size_t n, Get get) {
  std::vector<MeanStd> out;
  for (std::size_t j = 0; j < n; ++j) {
    std::vector<double> v;
    for (const MetricsReport& r : runs) v.push_back(get(r)[j]);
    out.push_back(mean_std(v));
  }
  return out;
}

}  // namespace detail

/// \brief Mean and standard deviation of every metric over runs with the same number of tasks.
inline MetricsSummary aggregate_metrics(const std::vector<MetricsReport>& runs) {
  LVLA_CHECK(!runs.empty(), "aggregate_metrics: no runs to aggregate");
  const Index T = runs.front().num_tasks;
  for (std::size_t k = 0; k < runs.size(); ++k) {
    const MetricsReport& r = runs[k];
    LVLA_CHECK(r.num_tasks == T, "aggregate_metrics: run ", k, " has ", r.num_tasks,
               " tasks, run 0 has ", T);
    LVLA_CHECK(static_cast<Index>(r.final_success.size()) == T && static_cast<Index>(r.acc.size()) == T &&
                   static_cast<Index>(r.fwt.size()) == T && static_cast<Index>(r.auc.size()) == T &&
                   static_cast<Index>(r.forgetting.size()) == T - 1 &&
                   static_cast<Index>(r.nbt.size()) == T - 1,
               "aggregate_metrics: run ", k, " is not a complete report of ", T,
               " tasks (build reports with compute_metrics)");
  }
  MetricsSummary s;
  s.runs = runs.size();
  s.num_tasks = T;
  auto scalar = [&](double MetricsReport::*field) {
    std::vector<double> v;
    for (const MetricsReport& r : runs) v.push_back(r.*field);
    return detail::mean_std(v);
  };
  s.sr = scalar(&MetricsReport::sr);
  s.avg_forgetting = scalar(&MetricsReport::avg_forgetting);
  s.avg_acc = scalar(&MetricsReport::avg_acc);
  s.avg_fwt = scalar(&MetricsReport::avg_fwt);
  s.avg_nbt = scalar(&MetricsReport::avg_nbt);
  s.avg_auc = scalar(&MetricsReport::avg_auc);
  const std::size_t t = static_cast<std::size_t>(T);
  s.final_success = detail::mean_std_per_task(runs, t, [](const MetricsReport& r) -> const std::vector<double>& { return r.final_success; });
  s.forgetting = detail::mean_std_per_task(runs, t - 1, [](const MetricsReport& r) -> const std::vector<double>& { return r.forgetting; });
  s.acc = detail::mean_std_per_task(runs, t, [](const MetricsReport& r) -> const std::vector<double>& { return r.acc; });
  s.fwt = detail::mean_std_per_task(runs, t, [](const MetricsReport& r) -> const std::vector<double>& { return r.fwt; });
  s.nbt = detail::mean_std_per_task(runs, t - 1, [](const MetricsReport& r) -> const std::vector<double>& { return r.nbt; });
  s.auc = detail::mean_std_per_task(runs, t, [](const MetricsReport& r) -> const std::vector<double>& { return r.auc; });
  return s;
}

}  // namespace lvla
