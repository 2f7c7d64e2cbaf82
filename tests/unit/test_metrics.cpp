// Unit tests of the lifelong-learning metrics ([lifelong]): every formula on hand-made accuracy
// matrices whose expected values are worked out by hand in the comments, edge cases (T = 1,
// perfect retention, total forgetting, NaN = not evaluated), aggregation over runs, JSON / CSV
// export, and invalid input ([bad-input]); the ridge-regression linear probe against the primal
// closed form and on exactly linear data; the Wilson interval against hand values and the
// bootstrap intervals of SR against the analytic standard error ([intervals]).
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lvla/core/rng.hpp"
#include "linear_probe.hpp"  // tools/
#include "lvla/io/metrics_io.hpp"
#include "lvla/lifelong/intervals.hpp"
#include "lvla/lifelong/metrics.hpp"

using Catch::Contains;
using lvla::AccuracyMatrix;
using lvla::MetricsReport;

namespace {

const double NaN = std::numeric_limits<double>::quiet_NaN();

// Four tasks; task 0 improves after task 1 (backward transfer) before it is forgotten.
//          task: 0    1    2    3
//   after 0:   0.5   .    .    .
//   after 1:   0.7  0.6   .    .
//   after 2:   0.4  0.6  0.9   .
//   after 3:   0.2  0.3  0.8  1.0
AccuracyMatrix four_task_matrix() {
  return AccuracyMatrix::from_rows({{0.5, NaN, NaN, NaN},
                                    {0.7, 0.6, NaN, NaN},
                                    {0.4, 0.6, 0.9, NaN},
                                    {0.2, 0.3, 0.8, 1.0}});
}

// The value of `metric` (and `task`) in a "metric,task,value" CSV; NaN when the cell is empty.
double csv_value(const std::string& csv, const std::string& metric, const std::string& task) {
  std::istringstream in(csv);
  std::string line;
  const std::string key = metric + "," + task + ",";
  while (std::getline(in, line))
    if (line.rfind(key, 0) == 0) {
      const std::string v = line.substr(key.size());
      return v.empty() ? NaN : std::stod(v);
    }
  FAIL("no CSV row " << key);
  return NaN;
}

}  // namespace

TEST_CASE("metrics: SR, FOR, ACC on a four-task matrix", "[lifelong]") {
  const MetricsReport r = lvla::compute_metrics(four_task_matrix());
  REQUIRE(r.num_tasks == 4);
  // SR = (0.2 + 0.3 + 0.8 + 1.0) / 4 = 2.3 / 4 = 0.575
  CHECK(r.sr == Approx(0.575).margin(1e-15));
  REQUIRE(r.final_success.size() == 4);
  CHECK(r.final_success[1] == 0.3);
  // FOR_0 = max(0.5, 0.7, 0.4) - 0.2 = 0.5 (the max is at stage 1, not the diagonal)
  // FOR_1 = max(0.6, 0.6) - 0.3 = 0.3;  FOR_2 = 0.9 - 0.8 = 0.1;  FOR = 0.9 / 3 = 0.3
  REQUIRE(r.forgetting.size() == 3);
  CHECK(r.forgetting[0] == Approx(0.5).margin(1e-15));
  CHECK(r.forgetting[1] == Approx(0.3).margin(1e-15));
  CHECK(r.forgetting[2] == Approx(0.1).margin(1e-15));
  CHECK(r.avg_forgetting == Approx(0.3).margin(1e-15));
  // ACC_0 = 0.5; ACC_1 = (0.7 + 0.6) / 2 = 0.65; ACC_2 = (0.4 + 0.6 + 0.9) / 3 = 1.9 / 3;
  // ACC_3 = 2.3 / 4 = 0.575; mean = (0.5 + 0.65 + 0.633333 + 0.575) / 4 = 2.358333 / 4
  REQUIRE(r.acc.size() == 4);
  CHECK(r.acc[0] == Approx(0.5).margin(1e-15));
  CHECK(r.acc[1] == Approx(0.65).margin(1e-15));
  CHECK(r.acc[2] == Approx(1.9 / 3.0).margin(1e-15));
  CHECK(r.acc[3] == Approx(0.575).margin(1e-15));
  CHECK(r.avg_acc == Approx((0.5 + 0.65 + 1.9 / 3.0 + 0.575) / 4.0).margin(1e-15));
  CHECK_FALSE(r.fwt_from_curves);
}

TEST_CASE("metrics: LIBERO FWT, NBT, AUC with one checkpoint per stage", "[lifelong]") {
  const MetricsReport r = lvla::compute_metrics(four_task_matrix());
  // FWT_k = a[k][k]: 0.5, 0.6, 0.9, 1.0; FWT = 3.0 / 4 = 0.75
  REQUIRE(r.fwt.size() == 4);
  CHECK(r.fwt[0] == 0.5);
  CHECK(r.fwt[2] == 0.9);
  CHECK(r.avg_fwt == Approx(0.75).margin(1e-15));
  // NBT_0 = ((0.5-0.7) + (0.5-0.4) + (0.5-0.2)) / 3 = 0.2 / 3 (uses a[k][k], not the max)
  // NBT_1 = ((0.6-0.6) + (0.6-0.3)) / 2 = 0.15;  NBT_2 = (0.9 - 0.8) / 1 = 0.1
  // NBT = (0.066667 + 0.15 + 0.1) / 3 over the T-1 tasks that have a later stage
  REQUIRE(r.nbt.size() == 3);
  CHECK(r.nbt[0] == Approx(0.2 / 3.0).margin(1e-15));
  CHECK(r.nbt[1] == Approx(0.15).margin(1e-15));
  CHECK(r.nbt[2] == Approx(0.1).margin(1e-15));
  CHECK(r.avg_nbt == Approx((0.2 / 3.0 + 0.15 + 0.1) / 3.0).margin(1e-15));
  // AUC_0 = (0.5 + 0.7 + 0.4 + 0.2) / 4 = 0.45;  AUC_1 = (0.6 + 0.6 + 0.3) / 3 = 0.5
  // AUC_2 = (0.9 + 0.8) / 2 = 0.85;  AUC_3 = 1.0;  AUC = 2.8 / 4 = 0.7
  REQUIRE(r.auc.size() == 4);
  CHECK(r.auc[0] == Approx(0.45).margin(1e-15));
  CHECK(r.auc[1] == Approx(0.5).margin(1e-15));
  CHECK(r.auc[2] == Approx(0.85).margin(1e-15));
  CHECK(r.auc[3] == Approx(1.0).margin(1e-15));
  CHECK(r.avg_auc == Approx(0.7).margin(1e-15));
}

TEST_CASE("metrics: LIBERO FWT from per-epoch learning curves", "[lifelong]") {
  // Curves are frozen at their first maximum, then averaged over all evaluations:
  //   task 0: [0.0, 0.4, 0.8, 0.6] -> [0.0, 0.4, 0.8, 0.8], FWT_0 = 2.0 / 4 = 0.5
  //   task 1: [0.2, 0.6, 0.6, 0.3] -> first max at e=1 -> [0.2, 0.6, 0.6, 0.6] = 2.0 / 4 = 0.5
  //   task 2: [0.9]                -> 0.9
  //   task 3: [1.0, 0.0]           -> [1.0, 1.0] = 1.0
  const std::vector<std::vector<double>> curves = {
      {0.0, 0.4, 0.8, 0.6}, {0.2, 0.6, 0.6, 0.3}, {0.9}, {1.0, 0.0}};
  const MetricsReport r = lvla::compute_metrics(four_task_matrix(), curves);
  CHECK(r.fwt_from_curves);
  CHECK(r.fwt[0] == Approx(0.5).margin(1e-15));
  CHECK(r.fwt[1] == Approx(0.5).margin(1e-15));
  CHECK(r.fwt[2] == Approx(0.9).margin(1e-15));
  CHECK(r.fwt[3] == Approx(1.0).margin(1e-15));
  CHECK(r.avg_fwt == Approx(2.9 / 4.0).margin(1e-15));
  // AUC_0 = (FWT_0 + 0.7 + 0.4 + 0.2) / 4 = 1.8 / 4 = 0.45 (FWT_0 = 0.5 = a[0][0] by chance)
  // AUC_1 = (0.5 + 0.6 + 0.3) / 3 = 1.4 / 3 (FWT_1 = 0.5 differs from a[1][1] = 0.6)
  CHECK(r.auc[1] == Approx(1.4 / 3.0).margin(1e-15));
  // NBT still uses a[k][k]: unchanged.
  CHECK(r.nbt[1] == Approx(0.15).margin(1e-15));
}

TEST_CASE("metrics: a single task", "[lifelong]") {
  const MetricsReport r = lvla::compute_metrics(AccuracyMatrix::from_rows({{0.6}}));
  CHECK(r.sr == 0.6);
  CHECK(r.forgetting.empty());
  CHECK(std::isnan(r.avg_forgetting));  // no old task: FOR = (1 / 0) * 0 is undefined
  CHECK(r.acc == std::vector<double>{0.6});
  CHECK(r.avg_acc == 0.6);
  CHECK(r.avg_fwt == 0.6);
  CHECK(r.nbt.empty());
  CHECK(std::isnan(r.avg_nbt));
  CHECK(r.avg_auc == 0.6);  // AUC_0 = FWT_0 / 1
}

TEST_CASE("metrics: perfect retention and total forgetting", "[lifelong]") {
  const int T = 5;
  lvla::Mat<double> keep = lvla::Mat<double>::Constant(T, T, NaN);
  lvla::Mat<double> lose = lvla::Mat<double>::Constant(T, T, NaN);
  for (int t = 0; t < T; ++t)
    for (int i = 0; i <= t; ++i) {
      keep(t, i) = 0.9;
      lose(t, i) = i == t ? 1.0 : 0.0;
    }
  const MetricsReport k = lvla::compute_metrics(AccuracyMatrix(keep));
  CHECK(k.sr == Approx(0.9).margin(1e-15));
  CHECK(k.avg_forgetting == Approx(0.0).margin(1e-15));
  CHECK(k.avg_nbt == Approx(0.0).margin(1e-15));
  CHECK(k.avg_acc == Approx(0.9).margin(1e-15));
  CHECK(k.avg_auc == Approx(0.9).margin(1e-15));

  const MetricsReport l = lvla::compute_metrics(AccuracyMatrix(lose));
  // Only the last task survives: SR = 1 / 5; every old task lost all of it: FOR_i = 1, NBT_k = 1.
  CHECK(l.sr == Approx(0.2).margin(1e-15));
  for (double f : l.forgetting) CHECK(f == 1.0);
  CHECK(l.avg_forgetting == 1.0);
  CHECK(l.avg_nbt == 1.0);
  // ACC_t = 1 / (t + 1); AUC_k = (1 + 0 * (T-1-k)) / (T - k) = 1 / (5 - k)
  for (int t = 0; t < T; ++t) {
    CHECK(l.acc[t] == Approx(1.0 / (t + 1)).margin(1e-15));
    CHECK(l.auc[t] == Approx(1.0 / (T - t)).margin(1e-15));
  }
  CHECK(l.avg_fwt == 1.0);
}

TEST_CASE("metrics: NaN marks entries that were not evaluated", "[lifelong]") {
  AccuracyMatrix a = four_task_matrix();
  // Entries above the diagonal (zero-shot evaluations) are stored but used by no metric.
  a.set(0, 1, 0.05);
  a.set(1, 3, 0.0);
  const MetricsReport with_upper = lvla::compute_metrics(a);
  const MetricsReport plain = lvla::compute_metrics(four_task_matrix());
  CHECK(with_upper.sr == plain.sr);
  CHECK(with_upper.avg_forgetting == plain.avg_forgetting);
  CHECK(with_upper.avg_acc == plain.avg_acc);
  CHECK(with_upper.avg_nbt == plain.avg_nbt);
  CHECK(with_upper.avg_auc == plain.avg_auc);
  CHECK(with_upper.accuracy(0, 1) == 0.05);

  // Stage 1 evaluated only its own task: a[1][0] missing.
  a.set(1, 0, NaN);
  CHECK_FALSE(a.evaluated(1, 0));
  const MetricsReport r = lvla::compute_metrics(a);
  // FOR_0 = max(a[0][0] = 0.5, a[2][0] = 0.4) - 0.2 = 0.3 (was 0.5 with a[1][0] = 0.7)
  CHECK(r.forgetting[0] == Approx(0.3).margin(1e-15));
  CHECK(r.avg_forgetting == Approx((0.3 + 0.3 + 0.1) / 3.0).margin(1e-15));
  // ACC_1 cannot be computed; the average runs over the three complete stages.
  CHECK(std::isnan(r.acc[1]));
  CHECK(r.avg_acc == Approx((0.5 + 1.9 / 3.0 + 0.575) / 3.0).margin(1e-15));
  // NBT_0 = ((0.5-0.4) + (0.5-0.2)) / 2 = 0.2;  AUC_0 = (0.5 + 0.4 + 0.2) / 3 = 1.1 / 3
  CHECK(r.nbt[0] == Approx(0.2).margin(1e-15));
  CHECK(r.auc[0] == Approx(1.1 / 3.0).margin(1e-15));
  // SR only needs the final row.
  CHECK(r.sr == plain.sr);
}

TEST_CASE("metrics: mean and standard deviation over runs", "[lifelong]") {
  const MetricsReport a = lvla::compute_metrics(four_task_matrix());
  AccuracyMatrix m2 = four_task_matrix();
  m2.set(3, 0, 0.6);  // run 2 keeps more of task 0
  const MetricsReport b = lvla::compute_metrics(m2);
  // run 2: SR = (0.6 + 0.3 + 0.8 + 1.0) / 4 = 0.675; FOR_0 = 0.7 - 0.6 = 0.1
  REQUIRE(b.sr == Approx(0.675).margin(1e-15));
  const lvla::MetricsSummary s = lvla::aggregate_metrics({a, b});
  CHECK(s.runs == 2);
  // mean SR = (0.575 + 0.675) / 2 = 0.625; sample stddev = |0.1| / sqrt(2)
  CHECK(s.sr.mean == Approx(0.625).margin(1e-15));
  CHECK(s.sr.stddev == Approx(0.1 / std::sqrt(2.0)).margin(1e-15));
  CHECK(s.sr.count == 2);
  // FOR_0: 0.5 and 0.1 -> mean 0.3, stddev 0.4 / sqrt(2)
  CHECK(s.forgetting[0].mean == Approx(0.3).margin(1e-15));
  CHECK(s.forgetting[0].stddev == Approx(0.4 / std::sqrt(2.0)).margin(1e-15));
  // Identical per-task entries have zero spread.
  CHECK(s.forgetting[2].stddev == Approx(0.0).margin(1e-15));

  const lvla::MetricsSummary one = lvla::aggregate_metrics({a});
  CHECK(one.sr.mean == a.sr);
  CHECK(std::isnan(one.sr.stddev));  // no spread from one run

  // Runs where a metric is undefined are left out of its statistics.
  AccuracyMatrix m3 = four_task_matrix();
  m3.set(1, 0, NaN);
  const lvla::MetricsSummary partial = lvla::aggregate_metrics({a, lvla::compute_metrics(m3)});
  CHECK(partial.acc[1].count == 1);
  CHECK(partial.acc[1].mean == Approx(0.65).margin(1e-15));
  CHECK(partial.acc[0].count == 2);
}

TEST_CASE("metrics: a run evaluated once after training on every task (offline Joint)", "[lifelong]") {
  // Only the final row: 0.2, 0.3, 0.8, 1.0 -> SR 0.575, as from the full matrix.
  AccuracyMatrix final_only(4);
  for (lvla::Index i = 0; i < 4; ++i) final_only.set(3, i, four_task_matrix().at(3, i));
  CHECK_THROWS_WITH(lvla::compute_metrics(final_only), Contains("diagonal entry a[0][0] is missing"));
  const MetricsReport r = lvla::compute_final_metrics(final_only);
  CHECK(r.num_tasks == 4);
  CHECK(r.sr == Approx(0.575).margin(1e-15));
  REQUIRE(r.final_success.size() == 4);
  CHECK(r.final_success[2] == 0.8);
  // ACC_T is the final row's mean; nothing needing an earlier stage is defined.
  REQUIRE(r.acc.size() == 4);
  CHECK(r.acc[3] == Approx(0.575).margin(1e-15));
  CHECK(r.avg_acc == Approx(0.575).margin(1e-15));
  for (int t = 0; t < 3; ++t) CHECK(std::isnan(r.acc[static_cast<std::size_t>(t)]));
  REQUIRE(r.forgetting.size() == 3);
  REQUIRE(r.nbt.size() == 3);
  REQUIRE(r.fwt.size() == 4);
  REQUIRE(r.auc.size() == 4);
  for (double v : r.forgetting) CHECK(std::isnan(v));
  for (double v : r.fwt) CHECK(std::isnan(v));
  CHECK(std::isnan(r.avg_forgetting));
  CHECK(std::isnan(r.avg_fwt));
  CHECK(std::isnan(r.avg_nbt));
  CHECK(std::isnan(r.avg_auc));
  // Earlier rows of a full matrix are ignored, the final row is kept.
  const MetricsReport full = lvla::compute_final_metrics(four_task_matrix());
  CHECK(full.sr == r.sr);
  CHECK(std::isnan(full.accuracy(0, 0)));
  CHECK(full.accuracy(3, 1) == 0.3);
  CHECK(std::isnan(full.avg_forgetting));
  // It aggregates like any report: two runs, SR 0.575 and 0.675.
  AccuracyMatrix second(4);
  for (lvla::Index i = 0; i < 4; ++i) second.set(3, i, i == 0 ? 0.6 : four_task_matrix().at(3, i));
  const lvla::MetricsSummary s = lvla::aggregate_metrics({r, lvla::compute_final_metrics(second)});
  CHECK(s.sr.mean == Approx(0.625).margin(1e-15));
  CHECK(s.sr.count == 2);
  CHECK(s.avg_forgetting.count == 0);
  CHECK(std::isnan(s.avg_forgetting.mean));
  CHECK(s.final_success[0].mean == Approx(0.4).margin(1e-15));
  // An incomplete final row is refused.
  AccuracyMatrix missing(4);
  missing.set(3, 0, 0.5);
  CHECK_THROWS_WITH(lvla::compute_final_metrics(missing), Contains("final-row entry a[3][1] is missing"));
}

TEST_CASE("metrics: JSON and CSV export", "[lifelong][io]") {
  AccuracyMatrix m = four_task_matrix();
  m.set(1, 0, NaN);
  const MetricsReport r = lvla::compute_metrics(m);
  const nlohmann::json j = nlohmann::json::parse(lvla::metrics_to_json(r).dump());
  CHECK(j["num_tasks"] == 4);
  CHECK(j["SR"].get<double>() == Approx(0.575).margin(1e-15));
  CHECK(j["FOR"].get<double>() == Approx(r.avg_forgetting).margin(1e-15));
  CHECK(j["per_task"]["FOR"].size() == 3);
  CHECK(j["per_task"]["ACC"][1].is_null());      // NaN -> null
  CHECK(j["accuracy"][1][0].is_null());
  CHECK(j["accuracy"][0][1].is_null());
  CHECK(j["accuracy"][3][2].get<double>() == 0.8);
  CHECK(j["per_task"]["NBT"][0].get<double>() == Approx(0.2).margin(1e-15));

  const std::string csv = lvla::metrics_to_csv(r);
  CHECK(csv.rfind("metric,task,value\n", 0) == 0);
  CHECK(csv_value(csv, "SR", "") == Approx(0.575).margin(1e-15));
  CHECK(csv_value(csv, "FOR", "0") == Approx(0.3).margin(1e-15));
  CHECK(std::isnan(csv_value(csv, "ACC", "1")));
  CHECK(csv_value(csv, "a[3]", "2") == 0.8);  // %.17g round-trips exactly

  const lvla::MetricsSummary s = lvla::aggregate_metrics({r, lvla::compute_metrics(four_task_matrix())});
  const nlohmann::json js = lvla::metrics_to_json(s);
  CHECK(js["runs"] == 2);
  CHECK(js["SR"]["mean"].get<double>() == Approx(0.575).margin(1e-15));
  CHECK(js["per_task"]["ACC"][1]["count"] == 1);
  const std::string scsv = lvla::metrics_to_csv(s);
  CHECK(scsv.rfind("metric,task,mean,stddev,count\n", 0) == 0);
  // SR of both runs is 0.575: mean 0.575, zero spread, two runs counted.
  const std::size_t sr_row = scsv.find("\nSR,,");
  REQUIRE(sr_row != std::string::npos);
  const std::string sr_line = scsv.substr(sr_row + 1, scsv.find('\n', sr_row + 1) - sr_row - 1);
  CHECK(std::stod(sr_line.substr(4)) == Approx(0.575).margin(1e-15));
  CHECK(sr_line.substr(sr_line.size() - 4) == ",0,2");
}

TEST_CASE("metrics: invalid accuracy matrices are rejected", "[lifelong][bad-input]") {
  // Not square.
  CHECK_THROWS_WITH(AccuracyMatrix(lvla::Mat<double>::Constant(2, 3, 0.5)), Contains("square"));
  CHECK_THROWS_WITH(AccuracyMatrix::from_rows({{0.5, NaN}, {0.4}}), Contains("row 1 has 1 entries"));
  CHECK_THROWS_AS(AccuracyMatrix(lvla::Mat<double>(0, 0)), lvla::Error);
  CHECK_THROWS_AS(AccuracyMatrix(0), lvla::Error);
  // Outside [0, 1] (success rates, not percentages).
  CHECK_THROWS_WITH(AccuracyMatrix::from_rows({{0.5, NaN}, {1.2, 0.9}}), Contains("a[1][0]"));
  CHECK_THROWS_WITH(AccuracyMatrix::from_rows({{-0.1}}), Contains("[0, 1]"));
  CHECK_THROWS_AS(AccuracyMatrix::from_rows({{80.0}}), lvla::Error);
  CHECK_THROWS_AS(AccuracyMatrix::from_rows({{std::numeric_limits<double>::infinity()}}), lvla::Error);
  AccuracyMatrix a(2);
  CHECK_THROWS_AS(a.set(0, 0, 1.5), lvla::Error);
  CHECK_THROWS_AS(a.set(2, 0, 0.5), lvla::Error);
  // Missing diagonal or final row.
  CHECK_THROWS_WITH(lvla::compute_metrics(AccuracyMatrix::from_rows({{NaN, NaN}, {0.4, 0.9}})),
                    Contains("diagonal entry a[0][0]"));
  CHECK_THROWS_WITH(lvla::compute_metrics(AccuracyMatrix::from_rows({{0.8, NaN}, {NaN, 0.9}})),
                    Contains("final-row entry a[1][0]"));
  CHECK_THROWS_WITH(lvla::compute_metrics(AccuracyMatrix(3)), Contains("diagonal"));
  // Learning curves: one per task, success rates only.
  CHECK_THROWS_WITH(lvla::compute_metrics(four_task_matrix(), {{0.5}}), Contains("one learning curve per task"));
  CHECK_THROWS_WITH(lvla::compute_metrics(four_task_matrix(), {{0.5}, {}, {0.9}, {1.0}}),
                    Contains("task 1 is empty"));
  CHECK_THROWS_WITH(lvla::compute_metrics(four_task_matrix(), {{0.5}, {0.6}, {NaN}, {1.0}}),
                    Contains("task 2, evaluation 0"));
  // Aggregation needs runs of one length.
  CHECK_THROWS_AS(lvla::aggregate_metrics({}), lvla::Error);
  CHECK_THROWS_WITH(lvla::aggregate_metrics({lvla::compute_metrics(four_task_matrix()),
                                             lvla::compute_metrics(AccuracyMatrix::from_rows({{0.6}}))}),
                    Contains("run 1 has 1 tasks"));
}

namespace {

lvla::Mat<double> normal_matrix(lvla::Index rows, lvla::Index cols, lvla::Rng& rng) {
  lvla::Mat<double> m(rows, cols);
  for (lvla::Index i = 0; i < rows; ++i)
    for (lvla::Index j = 0; j < cols; ++j) m(i, j) = rng.normal();
  return m;
}

}  // namespace

TEST_CASE("RidgeProbe: the dual fit equals the primal closed form", "[lifelong][probe]") {
  lvla::Rng rng(11);
  // both regimes: more samples than features, and more features than samples (the probe's use)
  for (const auto& dims : std::vector<std::pair<lvla::Index, lvla::Index>>{{30, 6}, {12, 40}}) {
    const lvla::Index n = dims.first, d = dims.second, k = 3;
    const lvla::Mat<double> X = normal_matrix(n, d, rng).array() * 2.0 + 0.5;
    const lvla::Mat<double> Y = normal_matrix(n, k, rng);
    const double lambda = 0.7;
    lvla::RidgeProbe p;
    p.fit(X, Y, lambda);
    // primal: W = (Xc^T Xc + lambda I)^-1 Xc^T Yc, intercept from the means
    const Eigen::RowVectorXd mx = X.colwise().mean(), my = Y.colwise().mean();
    const lvla::Mat<double> Xc = X.rowwise() - mx, Yc = Y.rowwise() - my;
    lvla::Mat<double> G = Xc.transpose() * Xc;
    G.diagonal().array() += lambda;
    const lvla::Mat<double> W = G.ldlt().solve(Xc.transpose() * Yc);
    CHECK((p.weights() - W).cwiseAbs().maxCoeff() < 1e-9);
    const lvla::Mat<double> Xt = normal_matrix(5, d, rng);
    lvla::Mat<double> expected = (Xt.rowwise() - mx) * W;
    expected.rowwise() += my;
    CHECK((p.predict(Xt) - expected).cwiseAbs().maxCoeff() < 1e-9);
    CHECK(p.lambda() == lambda);
  }
}

TEST_CASE("fit_ridge_probe: recovers a linear map and picks the smallest penalty on noiseless data",
          "[lifelong][probe]") {
  lvla::Rng rng(5);
  const lvla::Index n = 60, d = 8;
  const lvla::Mat<double> X = normal_matrix(n, d, rng);
  const lvla::Mat<double> B = normal_matrix(d, 4, rng);
  lvla::Mat<double> Y = X * B;
  Y.rowwise() += Eigen::RowVector4d(1, -2, 0.5, 3);
  std::vector<int> split(static_cast<std::size_t>(n));
  for (std::size_t i = 0; i < split.size(); ++i) split[i] = i < 36 ? 0 : (i < 48 ? 1 : 2);
  const lvla::ProbeResult r = lvla::fit_ridge_probe(X, Y, split);
  CHECK(r.lambda_rel == 1e-6);
  REQUIRE(r.test_pred.rows() == 12);
  CHECK((r.test_pred - Y.bottomRows(12)).cwiseAbs().maxCoeff() < 1e-3);
  // with targets unrelated to the features the validation split prefers a heavy penalty, and the
  // test predictions shrink towards the training mean
  const lvla::Mat<double> noise = normal_matrix(n, 4, rng);
  const lvla::ProbeResult rn = lvla::fit_ridge_probe(X, noise, split);
  CHECK(rn.lambda_rel >= 1e-2);
  // grouped errors: two 2-D points per row, hand-checked
  const lvla::Mat<double> truth = lvla::Mat<double>::Zero(2, 4);
  lvla::Mat<double> pred(2, 4);
  pred << 3, 4, 1, 0,  // point 0: |(3, 4)|^2 = 25, point 1: 1
      0, 0, 0, 2;      // point 0: 0, point 1: 4
  const lvla::Vec<double> g = lvla::grouped_mse(pred, truth, 2);
  REQUIRE(g.size() == 2);
  CHECK(g[0] == Approx(12.5));
  CHECK(g[1] == Approx(2.5));
}

TEST_CASE("class_variance_share and one_hot: the share of variance the class means explain", "[lifelong][probe]") {
  lvla::Rng rng(11);
  const lvla::Mat<double> A = normal_matrix(6, 4, rng);
  // two classes holding the same six rows: equal means, share 0
  lvla::Mat<double> same(12, 4);
  same << A, A;
  const std::vector<int> halves = {0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1};
  CHECK(lvla::class_variance_share(same, halves, 2) == Approx(0.0).margin(1e-12));
  // rows equal to their class's mean: share 1
  lvla::Mat<double> tied(6, 4);
  for (int i = 0; i < 6; ++i) tied.row(i) = A.row(i % 2);
  CHECK(lvla::class_variance_share(tied, {0, 1, 0, 1, 0, 1}, 2) == Approx(1.0));
  // by hand: 1-D rows {0, 2 | 4, 6}: means 1 and 5 around 3, between 2 (4 + 4) = 16, total 9 + 1 + 1 + 9 = 20
  lvla::Mat<double> x(4, 1);
  x << 0, 2, 4, 6;
  CHECK(lvla::class_variance_share(x, {0, 0, 1, 1}, 2) == Approx(0.8));
  CHECK(lvla::class_variance_share(lvla::Mat<double>::Ones(3, 2), {0, 1, 1}, 2) == 0.0);
  const lvla::Mat<double> Y = lvla::one_hot({2, 0, 1}, 3);
  CHECK(Y.rowwise().sum().isOnes());
  CHECK(Y(0, 2) == 1.0);
  CHECK(Y(1, 0) == 1.0);
  CHECK(Y(2, 1) == 1.0);
  CHECK_THROWS_WITH(lvla::one_hot({0, 3}, 3), Contains("label 3 of row 1"));
  CHECK_THROWS_WITH(lvla::one_hot({0}, 1), Contains("at least 2 classes"));
  CHECK_THROWS_WITH(lvla::class_variance_share(x, {0, 1}, 2), Contains("2 labels for 4 rows"));
  CHECK_THROWS_WITH(lvla::class_variance_share(x, {0, 0, 1, 2}, 2), Contains("label 2 of row 3"));
  // the probes' splits: 60 / 20 / 20 of a seeded permutation
  lvla::Rng a(5), b(5);
  const std::vector<int> split = lvla::three_way_split(10, a);
  CHECK(split == lvla::three_way_split(10, b));
  CHECK(std::count(split.begin(), split.end(), 0) == 6);
  CHECK(std::count(split.begin(), split.end(), 1) == 2);
  CHECK(std::count(split.begin(), split.end(), 2) == 2);
}

TEST_CASE("RidgeProbe and fit_ridge_probe refuse bad input", "[lifelong][probe][bad-input]") {
  lvla::Rng rng(3);
  lvla::RidgeProbe p;
  const lvla::Mat<double> X = normal_matrix(5, 3, rng), Y = normal_matrix(5, 2, rng);
  CHECK_THROWS_WITH(p.predict(X), Contains("fit first"));
  CHECK_THROWS_WITH(p.fit(X, Y, 0.0), Contains("lambda must be finite and > 0"));
  CHECK_THROWS_WITH(p.fit(X, normal_matrix(4, 2, rng), 1.0), Contains("expected 5 rows"));
  CHECK_THROWS_WITH(p.fit(X.topRows(1), Y.topRows(1), 1.0), Contains("at least 2 samples"));
  lvla::Mat<double> bad = X;
  bad(1, 1) = std::numeric_limits<double>::quiet_NaN();
  CHECK_THROWS_WITH(p.fit(bad, Y, 1.0), Contains("finite"));
  p.fit(X, Y, 1.0);
  CHECK_THROWS_WITH(p.predict(normal_matrix(2, 4, rng)), Contains("4 features"));
  CHECK_THROWS_WITH(lvla::fit_ridge_probe(X, Y, {0, 0, 1, 1}), Contains("must agree"));
  CHECK_THROWS_WITH(lvla::fit_ridge_probe(X, Y, {0, 0, 0, 1, 2}), Contains("at least 2 training, 2 validation"));
  CHECK_THROWS_WITH(lvla::fit_ridge_probe(X, Y, {0, 0, 1, 1, 3}), Contains("0, 1 or 2"));
  CHECK_THROWS_WITH(lvla::fit_ridge_probe(X, Y, {0, 0, 1, 1, 2}, {}), Contains("grid is empty"));
  CHECK_THROWS_WITH(lvla::fit_ridge_probe(X, Y, {0, 0, 1, 1, 2}, {-1.0}), Contains("finite and > 0"));
  CHECK_THROWS_WITH(lvla::grouped_mse(X, Y), Contains("shapes differ"));
  CHECK_THROWS_WITH(lvla::grouped_mse(Y, Y, 3), Contains("groups of 3"));
}

// ============================================================================================
// intervals of success rates
// ============================================================================================

TEST_CASE("wilson_interval: hand-computed ends, the edges 0 and n, and bad input", "[lifelong][intervals]") {
  // 5 of 10: centre 0.5, half-width 1.96 / (1 + 1.96^2 / 10) * sqrt(0.025 + 1.96^2 / 400)
  const lvla::Interval half = lvla::wilson_interval(5, 10);
  CHECK(half.estimate == 0.5);
  CHECK(half.lo == Approx(0.236593).epsilon(1e-5));
  CHECK(half.hi == Approx(0.763407).epsilon(1e-5));
  // 0 of 10: [0, z^2 / (n + z^2)]; 10 of 10 mirrors it
  const lvla::Interval none = lvla::wilson_interval(0, 10), all = lvla::wilson_interval(10, 10);
  CHECK(none.lo == 0.0);
  CHECK(none.hi == Approx(3.841459 / 13.841459).epsilon(1e-6));
  CHECK(all.hi == 1.0);
  CHECK(all.lo == Approx(1.0 - none.hi).epsilon(1e-12));
  // 8 of 10 (a textbook value: [0.490, 0.943])
  const lvla::Interval eight = lvla::wilson_interval(8, 10);
  CHECK(eight.lo == Approx(0.4902).margin(1e-4));
  CHECK(eight.hi == Approx(0.9433).margin(1e-4));
  // more trials, a narrower interval around the same fraction
  const lvla::Interval many = lvla::wilson_interval(50, 100);
  CHECK(many.hi - many.lo < half.hi - half.lo);
  CHECK_THROWS_WITH(lvla::wilson_interval(1, 0), Catch::Contains("n must be > 0"));
  CHECK_THROWS_WITH(lvla::wilson_interval(11, 10), Catch::Contains("successes"));
  CHECK_THROWS_WITH(lvla::wilson_interval(-1, 10), Catch::Contains("successes"));
}

namespace {

// One seed of `tasks` tasks with `episodes` episodes each, task i succeeding with probability p[i].
lvla::EpisodeOutcomes random_outcomes(lvla::Rng& rng, const std::vector<double>& p, int episodes) {
  lvla::EpisodeOutcomes x(1);
  for (double pi : p) {
    x[0].emplace_back();
    for (int e = 0; e < episodes; ++e) x[0].back().push_back(rng.uniform() < pi ? 1 : 0);
  }
  return x;
}

// The analytic standard error of one seed's SR (or paired SR difference) from its per-episode
// values d: sqrt(sum_i var_i / n_i) / T, with each task's plug-in variance.
double analytic_se(const std::vector<std::vector<double>>& d) {
  double var = 0;
  for (const auto& ep : d) {
    double m = 0, sq = 0;
    for (double v : ep) m += v / static_cast<double>(ep.size());
    for (double v : ep) sq += (v - m) * (v - m) / static_cast<double>(ep.size());
    var += sq / static_cast<double>(ep.size());
  }
  return std::sqrt(var) / static_cast<double>(d.size());
}

}  // namespace

TEST_CASE("bootstrap_sr and the paired difference: estimates, widths against the analytic error, seeds resampled",
          "[lifelong][intervals]") {
  lvla::Rng rng(9);
  const std::vector<double> p{0.1, 0.4, 0.7, 0.9};
  const lvla::EpisodeOutcomes a = random_outcomes(rng, p, 400);
  // b: a with about 15 % of the outcomes redrawn (strongly paired with a)
  lvla::EpisodeOutcomes b = a;
  for (std::size_t t = 0; t < p.size(); ++t)
    for (auto& v : b[0][t])
      if (rng.uniform() < 0.15) v = rng.uniform() < 0.3 ? 1 : 0;
  std::vector<std::vector<double>> da, dd;
  double sr_a = 0, sr_b = 0;
  for (std::size_t t = 0; t < p.size(); ++t) {
    da.emplace_back(a[0][t].begin(), a[0][t].end());
    dd.emplace_back();
    for (std::size_t e = 0; e < a[0][t].size(); ++e) dd.back().push_back(double(a[0][t][e]) - double(b[0][t][e]));
    for (std::size_t e = 0; e < a[0][t].size(); ++e) {
      sr_a += a[0][t][e] / (400.0 * 4.0);
      sr_b += b[0][t][e] / (400.0 * 4.0);
    }
  }
  const lvla::Interval ia = lvla::bootstrap_sr(a, 4000, 1);
  CHECK(ia.estimate == Approx(sr_a).epsilon(1e-12));
  CHECK(ia.lo < ia.estimate);
  CHECK(ia.hi > ia.estimate);
  // a one-seed percentile interval is about +- 1.96 analytic standard errors
  CHECK((ia.hi - ia.lo) / 2 == Approx(1.96 * analytic_se(da)).epsilon(0.1));
  const lvla::Interval id = lvla::paired_bootstrap_sr_difference(a, b, 4000, 1);
  CHECK(id.estimate == Approx(sr_a - sr_b).epsilon(1e-12));
  CHECK((id.hi - id.lo) / 2 == Approx(1.96 * analytic_se(dd)).epsilon(0.1));
  // pairing: the difference's interval is far narrower than the two SR intervals would make it
  const lvla::Interval ib = lvla::bootstrap_sr(b, 4000, 1);
  CHECK(id.hi - id.lo < 0.7 * std::sqrt(std::pow(ia.hi - ia.lo, 2) + std::pow(ib.hi - ib.lo, 2)));
  // the same seed, the same interval; identical methods differ by exactly 0
  const lvla::Interval again = lvla::paired_bootstrap_sr_difference(a, b, 4000, 1);
  CHECK(again.lo == id.lo);
  CHECK(again.hi == id.hi);
  const lvla::Interval zero = lvla::paired_bootstrap_sr_difference(a, a, 500, 3);
  CHECK((zero.estimate == 0.0 && zero.lo == 0.0 && zero.hi == 0.0));
  CHECK(!zero.excludes_zero());
  // always succeeding against never: +1, decided
  lvla::EpisodeOutcomes ones = a, zeros = a;
  for (auto& t : ones[0]) std::fill(t.begin(), t.end(), 1);
  for (auto& t : zeros[0]) std::fill(t.begin(), t.end(), 0);
  const lvla::Interval full = lvla::paired_bootstrap_sr_difference(ones, zeros, 500, 3);
  CHECK((full.estimate == 1.0 && full.lo == 1.0 && full.hi == 1.0 && full.excludes_zero()));
  // seeds are resampled: one seed that always fails and one that always succeeds leave the
  // mean anywhere in [0, 1] (resampled means are 0, 0.5 or 1)
  lvla::EpisodeOutcomes two = {zeros[0], ones[0]};
  const lvla::Interval seeds = lvla::bootstrap_sr(two, 2000, 4);
  CHECK(seeds.estimate == 0.5);
  CHECK(seeds.lo == 0.0);
  CHECK(seeds.hi == 1.0);
}

TEST_CASE("bootstrap intervals: ragged, empty or unpaired outcomes are errors", "[lifelong][intervals][bad-input]") {
  const lvla::EpisodeOutcomes a = {{{1, 0, 1}, {0, 0}}};
  CHECK_THROWS_WITH(lvla::bootstrap_sr({}), Catch::Contains("no seeds"));
  CHECK_THROWS_WITH(lvla::bootstrap_sr({{{1}, {}}}), Catch::Contains("task 1 has no episodes"));
  CHECK_THROWS_WITH(lvla::bootstrap_sr({{{1}}, {{1}, {0}}}), Catch::Contains("seed 1 has 2 tasks"));
  CHECK_THROWS_WITH(lvla::bootstrap_sr({{{2}}}), Catch::Contains("outcome 2"));
  CHECK_THROWS_WITH(lvla::bootstrap_sr(a, 10), Catch::Contains("resamples"));
  CHECK_THROWS_WITH(lvla::bootstrap_sr(a, 1000, 0, 1.0), Catch::Contains("level"));
  CHECK_THROWS_WITH(lvla::paired_bootstrap_sr_difference(a, {{{1, 0, 1}, {0}}}), Catch::Contains("same episodes"));
  CHECK_THROWS_WITH(lvla::paired_bootstrap_sr_difference(a, {{{1, 0, 1}}}), Catch::Contains("tasks"));
  CHECK_NOTHROW(lvla::paired_bootstrap_sr_difference(a, a, 100));
}
