// Metrics as JSON and CSV (what lvla_lifelong writes: run.json's "metrics", summary.json,
// results.csv). NaN (a metric that cannot be computed) is JSON null and an empty CSV cell.
#pragma once

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lvla/lifelong/metrics.hpp"

namespace lvla {

// ---- export ------------------------------------------------------------------------------------

namespace detail {

/// A number, or null for NaN (JSON has no NaN).
inline nlohmann::json json_number(double v) {
  return std::isnan(v) ? nlohmann::json(nullptr) : nlohmann::json(v);
}
inline nlohmann::json json_numbers(const std::vector<double>& v) {
  nlohmann::json a = nlohmann::json::array();
  for (double x : v) a.push_back(json_number(x));
  return a;
}
inline nlohmann::json json_mean_std(const MeanStd& m) {
  return {{"mean", json_number(m.mean)}, {"stddev", json_number(m.stddev)}, {"count", m.count}};
}
inline nlohmann::json json_mean_stds(const std::vector<MeanStd>& v) {
  nlohmann::json a = nlohmann::json::array();
  for (const MeanStd& m : v) a.push_back(json_mean_std(m));
  return a;
}
/// A CSV number: shortest round-trip form ("%.17g"), empty for NaN.
inline std::string csv_number(double v) {
  if (std::isnan(v)) return "";
  return format_double(v);
}

}  // namespace detail

/// \brief A run's report as JSON: {"num_tasks", "accuracy" (rows, null = not evaluated), "SR",
/// "FOR", "ACC", "FWT", "NBT", "AUC" (averages), "per_task": {"final_success", "FOR", "ACC",
/// "FWT", "NBT", "AUC"}, "fwt_from_curves"}.
inline nlohmann::json metrics_to_json(const MetricsReport& r) {
  nlohmann::json acc = nlohmann::json::array();
  for (Index t = 0; t < r.accuracy.rows(); ++t) {
    nlohmann::json row = nlohmann::json::array();
    for (Index i = 0; i < r.accuracy.cols(); ++i) row.push_back(detail::json_number(r.accuracy(t, i)));
    acc.push_back(row);
  }
  return {{"num_tasks", r.num_tasks},
          {"accuracy", acc},
          {"SR", detail::json_number(r.sr)},
          {"FOR", detail::json_number(r.avg_forgetting)},
          {"ACC", detail::json_number(r.avg_acc)},
          {"FWT", detail::json_number(r.avg_fwt)},
          {"NBT", detail::json_number(r.avg_nbt)},
          {"AUC", detail::json_number(r.avg_auc)},
          {"fwt_from_curves", r.fwt_from_curves},
          {"per_task",
           {{"final_success", detail::json_numbers(r.final_success)},
            {"FOR", detail::json_numbers(r.forgetting)},
            {"ACC", detail::json_numbers(r.acc)},
            {"FWT", detail::json_numbers(r.fwt)},
            {"NBT", detail::json_numbers(r.nbt)},
            {"AUC", detail::json_numbers(r.auc)}}}};
}

/// \brief A summary as JSON: each metric as {"mean", "stddev", "count"}.
inline nlohmann::json metrics_to_json(const MetricsSummary& s) {
  return {{"runs", s.runs},
          {"num_tasks", s.num_tasks},
          {"SR", detail::json_mean_std(s.sr)},
          {"FOR", detail::json_mean_std(s.avg_forgetting)},
          {"ACC", detail::json_mean_std(s.avg_acc)},
          {"FWT", detail::json_mean_std(s.avg_fwt)},
          {"NBT", detail::json_mean_std(s.avg_nbt)},
          {"AUC", detail::json_mean_std(s.avg_auc)},
          {"per_task",
           {{"final_success", detail::json_mean_stds(s.final_success)},
            {"FOR", detail::json_mean_stds(s.forgetting)},
            {"ACC", detail::json_mean_stds(s.acc)},
            {"FWT", detail::json_mean_stds(s.fwt)},
            {"NBT", detail::json_mean_stds(s.nbt)},
            {"AUC", detail::json_mean_stds(s.auc)}}}};
}

/// \brief A run's report as long-format CSV, header "metric,task,value": one row per average
/// (task empty), per per-task value, and per accuracy entry ("a[t]", task i). NaN is empty.
inline std::string metrics_to_csv(const MetricsReport& r) {
  std::string out = "metric,task,value\n";
  auto row = [&out](const std::string& m, const std::string& task, double v) {
    out += m + "," + task + "," + detail::csv_number(v) + "\n";
  };
  row("SR", "", r.sr);
  row("FOR", "", r.avg_forgetting);
  row("ACC", "", r.avg_acc);
  row("FWT", "", r.avg_fwt);
  row("NBT", "", r.avg_nbt);
  row("AUC", "", r.avg_auc);
  auto per = [&row](const char* m, const std::vector<double>& v) {
    for (std::size_t i = 0; i < v.size(); ++i) row(m, std::to_string(i), v[i]);
  };
  per("final_success", r.final_success);
  per("FOR", r.forgetting);
  per("ACC", r.acc);
  per("FWT", r.fwt);
  per("NBT", r.nbt);
  per("AUC", r.auc);
  for (Index t = 0; t < r.accuracy.rows(); ++t)
    for (Index i = 0; i < r.accuracy.cols(); ++i)
      row("a[" + std::to_string(t) + "]", std::to_string(i), r.accuracy(t, i));
  return out;
}

/// \brief A summary as CSV, header "metric,task,mean,stddev,count".
inline std::string metrics_to_csv(const MetricsSummary& s) {
  std::string out = "metric,task,mean,stddev,count\n";
  auto row = [&out](const std::string& m, const std::string& task, const MeanStd& v) {
    out += m + "," + task + "," + detail::csv_number(v.mean) + "," + detail::csv_number(v.stddev) +
           "," + std::to_string(v.count) + "\n";
  };
  row("SR", "", s.sr);
  row("FOR", "", s.avg_forgetting);
  row("ACC", "", s.avg_acc);
  row("FWT", "", s.avg_fwt);
  row("NBT", "", s.avg_nbt);
  row("AUC", "", s.avg_auc);
  auto per = [&row](const char* m, const std::vector<MeanStd>& v) {
    for (std::size_t i = 0; i < v.size(); ++i) row(m, std::to_string(i), v[i]);
  };
  per("final_success", s.final_success);
  per("FOR", s.forgetting);
  per("ACC", s.acc);
  per("FWT", s.fwt);
  per("NBT", s.nbt);
  per("AUC", s.auc);
  return out;
}

}  // namespace lvla
