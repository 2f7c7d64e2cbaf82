// The LifelongVLA experiment on the bundled xArm tasks (paper section 5): for each method and
// seed, runs the 10-task stream on top of the pretrained frozen backbone — per task it collects
// that task's expert demonstrations, trains, and evaluates closed-loop on every task seen so far
// — fills the accuracy matrix, and writes results (JSON, CSV, markdown tables, plots) atomically
// after every task, so an interrupted run resumes from its last completed task.
#include <CLI/CLI.hpp>

#include <iostream>
#include <numeric>
#include <atomic>
#include <deque>
#include <mutex>
#include <set>
#include <sstream>
#include <thread>

#include "distributed.hpp"
#include "pipeline.hpp"
#include "run_settings.hpp"

using namespace lvla;
using namespace lvla_pipeline;

namespace {

struct RunResult {
  std::string method;
  std::uint64_t seed = 0;
  std::vector<std::string> order;
  AccuracyMatrix acc{1};
  std::vector<double> train_seconds, eval_seconds;
  std::vector<double> replay_bytes;  // per task
  Index trainable = 0;
  std::vector<double> paraphrase_success;  // final, per task (language robustness)
  // the last evaluation's outcome of every episode, per task: '1' success, '0' failure (empty:
  // not recorded, older runs); the pairing of the intervals between methods
  std::vector<std::string> final_outcomes;
  int completed = 0;
  RunSettings settings;  // what it was made with (run_settings.hpp)
  // Dual LoRA only (empty otherwise): after task t, the gate's mean alpha on each seen task's
  // cached contexts (row t has t + 1 entries), and the mean alpha of the current and of the
  // replay rows over task t's training steps.
  std::vector<std::vector<double>> gate_alpha;
  std::vector<std::vector<double>> gate_train_alpha;  // per task: {current, replay}
};

// A finished run's metrics: joint_offline has only the accuracy matrix's final row.
MetricsReport run_metrics(const RunResult& r) {
  return method_spec(r.method).offline ? compute_final_metrics(r.acc) : compute_metrics(r.acc);
}

nlohmann::json run_json(const RunResult& r) {
  nlohmann::json j;
  j["method"] = r.method;
  j["seed"] = r.seed;
  j["order"] = r.order;
  j["completed_tasks"] = r.completed;
  write_run_settings(r.settings, j);
  nlohmann::json a = nlohmann::json::array();
  for (Index t = 0; t < r.acc.num_tasks(); ++t) {
    nlohmann::json row = nlohmann::json::array();
    for (Index i = 0; i < r.acc.num_tasks(); ++i)
      row.push_back(r.acc.evaluated(t, i) ? nlohmann::json(r.acc.at(t, i)) : nlohmann::json(nullptr));
    a.push_back(row);
  }
  j["accuracy"] = a;
  j["train_seconds"] = r.train_seconds;
  j["eval_seconds"] = r.eval_seconds;
  j["replay_bytes_per_task"] = r.replay_bytes;
  j["trainable_parameters"] = r.trainable;
  j["paraphrase_success"] = r.paraphrase_success;
  if (!r.final_outcomes.empty()) j["final_episode_success"] = r.final_outcomes;
  if (!r.gate_alpha.empty()) {
    j["gate_alpha"] = r.gate_alpha;
    j["gate_train_alpha"] = r.gate_train_alpha;
  }
  if (r.completed == r.acc.num_tasks()) j["metrics"] = metrics_to_json(run_metrics(r));
  return j;
}

// A JSON list of lists of numbers, where null (how NaN is written: nothing measured) reads back
// as NaN; an absent key (older runs) gives no rows.
std::vector<std::vector<double>> number_rows(const nlohmann::json& j, const char* key) {
  std::vector<std::vector<double>> out;
  if (!j.contains(key)) return out;
  for (const auto& row : j.at(key)) {
    out.emplace_back();
    for (const auto& v : row) out.back().push_back(v.is_null() ? std::nan("") : v.get<double>());
  }
  return out;
}

RunResult run_from_json(const nlohmann::json& j, Index tasks) {
  RunResult r;
  r.method = j.at("method").get<std::string>();
  r.seed = j.at("seed").get<std::uint64_t>();
  r.order = j.at("order").get<std::vector<std::string>>();
  LVLA_CHECK(static_cast<Index>(r.order.size()) == tasks, "its order has ", r.order.size(), " tasks, expected ", tasks);
  const nlohmann::json& done = j.at("completed_tasks");
  LVLA_CHECK(done.is_number_integer() && done.get<long long>() >= 0 && done.get<long long>() <= tasks,
             "completed_tasks must be an integer in [0, ", tasks, "], got ", done.dump());
  r.completed = done.get<int>();
  r.settings = read_run_settings(j);
  r.acc = AccuracyMatrix(tasks);
  const auto& a = j.at("accuracy");
  LVLA_CHECK(a.is_array() && static_cast<Index>(a.size()) == tasks, "accuracy must be ", tasks, " rows");
  for (const auto& row : a)
    LVLA_CHECK(row.is_array() && static_cast<Index>(row.size()) == tasks, "accuracy rows must have ", tasks, " entries");
  for (Index t = 0; t < tasks; ++t)
    for (Index i = 0; i < tasks; ++i)
      if (!a.at(static_cast<std::size_t>(t)).at(static_cast<std::size_t>(i)).is_null())
        r.acc.set(t, i, a[static_cast<std::size_t>(t)][static_cast<std::size_t>(i)].get<double>());
  r.train_seconds = j.at("train_seconds").get<std::vector<double>>();
  r.eval_seconds = j.at("eval_seconds").get<std::vector<double>>();
  r.replay_bytes = j.at("replay_bytes_per_task").get<std::vector<double>>();
  r.trainable = j.at("trainable_parameters").get<Index>();
  r.paraphrase_success = j.value("paraphrase_success", std::vector<double>{});
  r.final_outcomes = j.value("final_episode_success", std::vector<std::string>{});
  if (!r.final_outcomes.empty()) {
    LVLA_CHECK(static_cast<Index>(r.final_outcomes.size()) == tasks && r.completed == tasks, "final_episode_success must "
               "have one entry per task, and only in a finished run; got ", r.final_outcomes.size(), " entries after ",
               r.completed, " of ", tasks, " tasks");
    for (Index i = 0; i < tasks; ++i) {
      const std::string& o = r.final_outcomes[static_cast<std::size_t>(i)];
      LVLA_CHECK(static_cast<int>(o.size()) == r.settings.final_episodes && o.find_first_not_of("01") == std::string::npos,
                 "final_episode_success[", i, "] must be ", r.settings.final_episodes, " characters 0 or 1, got '", o, "'");
      const double rate = static_cast<double>(std::count(o.begin(), o.end(), '1')) / static_cast<double>(o.size());
      LVLA_CHECK(r.acc.evaluated(tasks - 1, i) && std::abs(r.acc.at(tasks - 1, i) - rate) < 1e-9,
                 "final_episode_success[", i, "] has a success rate of ", rate, ", the accuracy matrix's last row ",
                 r.acc.at(tasks - 1, i));
    }
  }
  r.gate_alpha = number_rows(j, "gate_alpha");
  r.gate_train_alpha = number_rows(j, "gate_train_alpha");
  for (Index t = 0; t < tasks; ++t)
    for (Index i = 0; i <= t; ++i)
      if (r.acc.evaluated(t, i))
        LVLA_CHECK(r.acc.at(t, i) >= 0.0 && r.acc.at(t, i) <= 1.0, "accuracy[", t, "][", i, "] = ", r.acc.at(t, i),
                   " is not a success rate in [0, 1]");
  return r;
}

// A run record read from `path` (run.json, or the one inside a snapshot); every defect is an
// lvla::Error naming the file.
RunResult read_run_record(const std::string& path, Index tasks) {
  std::ifstream f(path);
  LVLA_CHECK(f.good(), "cannot read the run record '", path, "'");
  try {
    nlohmann::json j;
    f >> j;
    return run_from_json(j, tasks);
  } catch (const nlohmann::json::exception& e) {
    throw Error(detail::cat("the run record '", path, "' is malformed: ", e.what()));
  } catch (const Error& e) {
    throw Error(detail::cat("the run record '", path, "' is malformed: ", e.what()));
  }
}

// A run's state after `completed` finished tasks: <run>/state/task-<completed>, one snapshot each.
std::string snapshot_dir(const std::string& run_dir, int completed) {
  char b[32];
  std::snprintf(b, sizeof b, "task-%04d", completed);
  return run_dir + "/state/" + b;
}

// The newest complete snapshot of a run (its task count; 0: none). Damaged or incomplete ones
// are reported and skipped, so a resume falls back to the one before.
int latest_snapshot(const std::string& run_dir, Index tasks, const std::string& tag) {
  for (int k = static_cast<int>(tasks); k >= 1; --k) {
    const std::string d = snapshot_dir(run_dir, k);
    if (!std::filesystem::exists(d)) continue;
    std::string why;
    if (snapshot_valid(d, &why)) return k;
    std::printf("%s note: skipping snapshot %s: %s\n", tag.c_str(), d.c_str(), why.c_str());
  }
  return 0;
}

// Keeps the newest two snapshots (the current one and a fallback), removes the older ones.
void prune_snapshots(const std::string& run_dir, int completed) {
  for (int k = completed - 2; k >= 1; --k) {
    std::error_code ec;
    std::filesystem::remove_all(snapshot_dir(run_dir, k), ec);
  }
}

std::string pct(double v) {
  if (std::isnan(v)) return "-";
  char b[32];
  std::snprintf(b, sizeof b, "%.1f", 100 * v);
  return b;
}
std::string pct_ms(const MeanStd& m) {
  if (std::isnan(m.mean)) return "-";
  char b[48];
  if (m.count > 1) std::snprintf(b, sizeof b, "%.1f ± %.1f", 100 * m.mean, 100 * m.stddev);
  else std::snprintf(b, sizeof b, "%.1f", 100 * m.mean);
  return b;
}

// Every run's metrics and their aggregate, per method.
struct MethodMetrics {
  std::vector<MetricsReport> runs;
  MetricsSummary summary;
};
std::map<std::string, MethodMetrics> method_metrics(const std::map<std::string, std::vector<RunResult>>& runs) {
  std::map<std::string, MethodMetrics> out;
  for (const auto& kv : runs) {
    MethodMetrics& m = out[kv.first];
    for (const RunResult& r : kv.second) m.runs.push_back(run_metrics(r));
    m.summary = aggregate_metrics(m.runs);
  }
  return out;
}

// A run's last-evaluation outcomes as [task][episode] (empty when the run did not record them).
std::vector<std::vector<std::uint8_t>> run_outcomes(const RunResult& r) {
  std::vector<std::vector<std::uint8_t>> out;
  for (const std::string& o : r.final_outcomes) {
    out.emplace_back();
    for (char c : o) out.back().push_back(c == '1' ? 1 : 0);
  }
  return out;
}

// The outcomes of a method's runs of `seeds` (every one recorded, else empty), seed by seed.
EpisodeOutcomes method_outcomes(const std::vector<RunResult>& runs, const std::vector<std::uint64_t>& seeds) {
  EpisodeOutcomes out;
  for (std::uint64_t seed : seeds) {
    const auto it = std::find_if(runs.begin(), runs.end(), [&](const RunResult& r) { return r.seed == seed; });
    if (it == runs.end() || it->final_outcomes.empty()) return {};
    out.push_back(run_outcomes(*it));
  }
  return out;
}

std::string pct_interval(const Interval& v, int decimals = 1) {
  char b[64];
  std::snprintf(b, sizeof b, "[%.*f, %.*f]", decimals, 100 * v.lo, decimals, 100 * v.hi);
  return b;
}

// The intervals of the tables: per task (Wilson, pooled over seeds), each method's SR and each
// pair's SR difference (bootstrap over seeds and episodes, lvla/lifelong/intervals.hpp).
void render_intervals(std::ostringstream& md, const std::map<std::string, std::vector<RunResult>>& runs, Index tasks) {
  md << "\n## Table 4: final success per task (%), pooled over seeds, with Wilson 95 % intervals\n\n"
     << "| Method | episodes / task |";
  for (Index i = 0; i < tasks; ++i) md << " " << i + 1 << " |";
  md << "\n|---|---|";
  for (Index i = 0; i < tasks; ++i) md << "---|";
  md << "\n";
  for (const auto& kv : runs) {
    std::vector<long long> k(static_cast<std::size_t>(tasks), 0);
    long long n = 0;
    bool known = true;
    for (const RunResult& r : kv.second) {
      const int e = r.settings.final_episodes;
      known = known && e > 0;
      n += e;
      for (Index i = 0; i < tasks; ++i) k[static_cast<std::size_t>(i)] += std::llround(r.acc.at(tasks - 1, i) * e);
    }
    md << "| " << kv.first << " | " << (known ? std::to_string(n) : std::string("-")) << " |";
    for (Index i = 0; i < tasks; ++i) {
      if (!known) {
        md << " - |";
        continue;
      }
      const Interval w = wilson_interval(k[static_cast<std::size_t>(i)], n);
      char b[64];
      std::snprintf(b, sizeof b, " %.0f [%.0f, %.0f] |", 100 * w.estimate, 100 * w.lo, 100 * w.hi);
      md << b;
    }
    md << "\n";
  }
  // SR with its bootstrap interval, and the paired differences on the seeds both methods ran
  md << "\n## Table 5: SR (%) with 95 % bootstrap intervals over seeds and episodes, and the paired differences\n\n"
     << "| Method | seeds | SR | 95 % interval |\n|---|---|---|---|\n";
  for (const auto& kv : runs) {
    std::vector<std::uint64_t> seeds;
    for (const RunResult& r : kv.second) seeds.push_back(r.seed);
    const EpisodeOutcomes o = method_outcomes(kv.second, seeds);
    md << "| " << kv.first << " | " << seeds.size() << " | ";
    if (o.empty()) {
      md << pct(std::accumulate(kv.second.begin(), kv.second.end(), 0.0,
                                [&](double a, const RunResult& r) { return a + run_metrics(r).sr; }) /
                static_cast<double>(kv.second.size()))
         << " | - (episode outcomes not recorded) |\n";
      continue;
    }
    const Interval v = bootstrap_sr(o);
    md << pct(v.estimate) << " | " << pct_interval(v) << " |\n";
  }
  std::ostringstream pairs;
  for (auto a = runs.begin(); a != runs.end(); ++a)
    for (auto b = std::next(a); b != runs.end(); ++b) {
      std::vector<std::uint64_t> common;
      for (const RunResult& ra : a->second)
        for (const RunResult& rb : b->second)
          if (ra.seed == rb.seed && ra.settings.final_episodes == rb.settings.final_episodes) common.push_back(ra.seed);
      std::sort(common.begin(), common.end());
      const EpisodeOutcomes oa = method_outcomes(a->second, common), ob = method_outcomes(b->second, common);
      if (common.empty() || oa.empty() || ob.empty()) continue;
      const Interval d = paired_bootstrap_sr_difference(oa, ob);
      char b1[32];
      std::snprintf(b1, sizeof b1, "%+.1f", 100 * d.estimate);
      pairs << "| " << a->first << " - " << b->first << " | " << common.size() << " | " << b1 << " | "
            << pct_interval(d) << " | "
            << (d.excludes_zero() ? (d.estimate > 0 ? a->first : b->first) + " ahead" : std::string("not decided"))
            << " |\n";
    }
  if (!pairs.str().empty())
    md << "\nSR difference (points), paired on the same seeds and episodes:\n\n"
       << "| Pair | seeds | difference | 95 % interval | verdict |\n|---|---|---|---|---|\n"
       << pairs.str();
}

// Tables 1-3 of the paper, as markdown, from the finished runs grouped by method.
std::string render_tables(const std::map<std::string, std::vector<RunResult>>& runs, Index tasks) {
  const std::map<std::string, MethodMetrics> metrics = method_metrics(runs);
  std::ostringstream md;
  auto header = [&](const char* first) {
    md << "| " << first;
    for (Index i = 0; i < tasks; ++i) md << " | " << i + 1;
    md << " | Avg. |\n|---";
    for (Index i = 0; i <= tasks; ++i) md << "|---";
    md << "|\n";
  };
  md << "## Table 1: success rate (SR, %) after the whole stream\n\n";
  header("Method");
  for (const auto& kv : runs) {
    const MetricsSummary& s = metrics.at(kv.first).summary;
    md << "| " << kv.first;
    for (Index i = 0; i < tasks; ++i) md << " | " << pct_ms(s.final_success[static_cast<std::size_t>(i)]);
    md << " | " << pct_ms(s.sr) << " |\n";
  }
  md << "\n## Table 2: forgetting rate (FOR, %), lower is better\n\n";
  header("Method");
  for (const auto& kv : runs) {
    const MetricsSummary& s = metrics.at(kv.first).summary;
    const bool offline = method_spec(kv.first).offline;  // evaluated once: no forgetting to measure
    md << "| " << kv.first;
    for (Index i = 0; i < tasks; ++i)
      md << " | " << (i + 1 < tasks ? pct_ms(s.forgetting[static_cast<std::size_t>(i)]) : std::string(offline ? "-" : "0"));
    md << " | " << pct_ms(s.avg_forgetting) << " |\n";
  }
  md << "\n## Table 3: memory, trainable parameters, SR and FOR\n\n";
  md << "| Method | Memory cost | Trainable params | Avg. SR | Avg. FOR | ACC (mean over stages) | wall time / task |\n";
  md << "|---|---|---|---|---|---|---|\n";
  for (const auto& kv : runs) {
    double bytes = 0, secs = 0;
    Index nb = 0, ns = 0;
    // (joint_offline's one stage is divided over the stream's tasks, as the others' stages are)
    const Index per_stage = method_spec(kv.first).offline ? tasks : 1;
    for (const RunResult& r : kv.second) {
      for (double b : r.replay_bytes) bytes += b, ++nb;
      for (std::size_t t = 0; t < r.train_seconds.size(); ++t) secs += r.train_seconds[t] + r.eval_seconds[t], ns += per_stage;
    }
    const MetricsSummary& s = metrics.at(kv.first).summary;
    char mem[48], par[32], tm[32];
    std::snprintf(mem, sizeof mem, "%.3f MiB / task", nb ? bytes / nb / (1024.0 * 1024.0) : 0.0);
    std::snprintf(par, sizeof par, "%.3fM", kv.second.front().trainable / 1e6);
    std::snprintf(tm, sizeof tm, "%.0f s", ns ? secs / ns : 0.0);
    md << "| " << kv.first << " | " << mem << " | " << par << " | " << pct_ms(s.sr) << " | " << pct_ms(s.avg_forgetting)
       << " | " << pct_ms(s.avg_acc) << " | " << tm << " |\n";
  }
  bool any_para = false;
  for (const auto& kv : runs)
    for (const RunResult& r : kv.second) any_para = any_para || !r.paraphrase_success.empty();
  if (any_para) {
    md << "\n## Language robustness: final SR (%) with paraphrased instructions\n\n";
    header("Method");
    for (const auto& kv : runs) {
      md << "| " << kv.first;
      std::vector<double> avg(static_cast<std::size_t>(tasks), 0.0);
      int n = 0;
      for (const RunResult& r : kv.second)
        if (!r.paraphrase_success.empty()) {
          for (Index i = 0; i < tasks; ++i) avg[static_cast<std::size_t>(i)] += r.paraphrase_success[static_cast<std::size_t>(i)];
          ++n;
        }
      double all = 0;
      for (Index i = 0; i < tasks; ++i) {
        md << " | " << (n ? pct(avg[static_cast<std::size_t>(i)] / n) : "-");
        all += n ? avg[static_cast<std::size_t>(i)] / n : 0;
      }
      md << " | " << (n ? pct(all / tasks) : "-") << " |\n";
    }
  }
  render_intervals(md, runs, tasks);
  return md.str();
}

// The process figure: stability-plasticity scatter and ACC_t over tasks, via gnuplot when present.
void render_plots(const std::map<std::string, std::vector<RunResult>>& runs, Index tasks, const std::string& out) {
  const std::map<std::string, MethodMetrics> metrics = method_metrics(runs);
  std::ostringstream scatter;
  // the scatter's axes span its points with a margin (not the whole 0-100 square), and each
  // method has the colour (linetype) of its ACC_t line: the k-th method, linetype k
  double x_lo = 100, x_hi = 0, y_lo = 100, y_hi = 0;
  int lt = 0;
  for (const auto& kv : runs) {
    ++lt;
    const MetricsSummary& s = metrics.at(kv.first).summary;
    // plasticity: mean accuracy on a task right after learning it (FWT); stability: 1 - FOR
    const double plast = s.avg_fwt.mean;
    if (std::isnan(plast)) continue;  // joint_offline: evaluated once, at the end
    const double stab = 100 * (1 - (std::isnan(s.avg_forgetting.mean) ? 0 : s.avg_forgetting.mean));
    scatter << "\"" << kv.first << "\" " << stab << " " << 100 * plast << " " << lt << "\n";
    x_lo = std::min(x_lo, stab), x_hi = std::max(x_hi, stab);
    y_lo = std::min(y_lo, 100 * plast), y_hi = std::max(y_hi, 100 * plast);
  }
  const auto span = [](double lo, double hi) {  // [lo - 10, hi + 10] in steps of 10, within [0, 105]
    if (lo > hi) return std::make_pair(0.0, 105.0);
    return std::make_pair(std::max(0.0, 10 * std::floor(lo / 10) - 10), std::min(105.0, 10 * std::ceil(hi / 10) + 10));
  };
  const auto xr = span(x_lo, x_hi), yr = span(y_lo, y_hi);
  write_text_atomic(out + "/stability_plasticity.dat", scatter.str());
  if (std::system("command -v gnuplot >/dev/null 2>&1") != 0) {
    std::printf("gnuplot not found: plot data written to %s/*.dat\n", out.c_str());
    return;
  }
  // ACC_t per method as columns
  std::ostringstream tr;
  tr << "task";
  for (const auto& kv : runs) tr << " " << kv.first;
  tr << "\n";
  std::vector<std::vector<double>> cols;
  for (const auto& kv : runs) {
    const MetricsSummary& s = metrics.at(kv.first).summary;
    std::vector<double> c;
    for (Index t = 0; t < tasks; ++t) c.push_back(100 * s.acc[static_cast<std::size_t>(t)].mean);  // NaN: not evaluated
    cols.push_back(c);
  }
  for (Index t = 0; t < tasks; ++t) {
    tr << t + 1;
    for (const auto& c : cols) {
      const double v = c[static_cast<std::size_t>(t)];
      if (std::isnan(v)) tr << " NaN";  // (gnuplot skips it)
      else tr << " " << v;
    }
    tr << "\n";
  }
  write_text_atomic(out + "/acc_over_tasks_columns.dat", tr.str());
  // process.gp (kept, to re-plot by hand) draws process.png; this run draws with a copy of its
  // own into a temporary image renamed when done, so runs finishing together into one folder
  // neither share a file nor leave a half-written image
  const std::string png = out + "/process.png";
  const std::string pid = std::to_string(static_cast<long>(::getpid()));
  const std::string png_tmp = png + ".tmp." + pid, gp_tmp = out + "/process.gp.tmp." + pid;
  const auto script = [&](const std::string& image) {
    std::ostringstream gp;
    gp << "set terminal png size 1200,500 noenhanced\nset output '" << image << "'\nset multiplot layout 1,2\n"
       << "set title 'Stability-plasticity trade-off'\nset xlabel 'stability: 100 - FOR (%)'\n"
       << "set ylabel 'plasticity: accuracy right after learning (%)'\nset grid\nset key off\n"
       << "set xrange [" << xr.first << ":" << xr.second << "]\nset yrange [" << yr.first << ":" << yr.second << "]\n"
       << "plot '" << out << "/stability_plasticity.dat' using 2:3:4 with points pt 7 ps 2 lc variable, "
       << "'' using 2:3:1 with labels offset 0,1.2\n"
       << "set title 'Incremental accuracy ACC_t'\nset xlabel 'tasks learned'\nset ylabel 'ACC_t (%)'\nset key outside right\n"
       << "set xrange [1:" << tasks << "]\nset yrange [0:105]\n"
       << "plot for [i=2:" << cols.size() + 1 << "] '" << out << "/acc_over_tasks_columns.dat' using 1:i with linespoints title columnhead(i)\n"
       << "unset multiplot\n";
    return gp.str();
  };
  write_text_atomic(out + "/process.gp", script(png));
  {
    std::ofstream f(gp_tmp, std::ios::binary | std::ios::trunc);
    f << script(png_tmp);
  }
  const std::string cmd = "gnuplot '" + gp_tmp + "' 2>/dev/null";
  const bool drawn = std::system(cmd.c_str()) == 0 && std::filesystem::exists(png_tmp);
  std::error_code ec;
  std::filesystem::remove(gp_tmp, ec);
  if (drawn) {
    std::filesystem::rename(png_tmp, png);
    std::printf("plots: %s\n", png.c_str());
  } else {
    std::filesystem::remove(png_tmp, ec);
    std::printf("gnuplot failed; plot data in %s/*.dat\n", out.c_str());
  }
}

// A finished run's final policy evaluated again with other sampler settings (--final-eval).
struct FinalEval {
  std::string method;
  std::uint64_t seed = 0;
  std::vector<double> success;        // per task of the order, at this call's settings
  std::vector<double> stream_success; // the stream's own last row, for comparison
  double seconds = 0;
};

// The final evaluations (--final-eval) as a markdown table: per method, the success per task
// at this call's settings and the stream's own last row, each the mean (+- std) over seeds.
std::string render_final_eval(const std::vector<FinalEval>& evals, const std::string& label) {
  std::map<std::string, std::vector<const FinalEval*>> by_method;
  for (const FinalEval& e : evals) by_method[e.method].push_back(&e);
  const std::size_t T = evals.front().success.size();
  std::ostringstream md;
  md << "## Final evaluation: " << label << "\n\nSuccess rate (%) of each finished run's final policy, against the "
     << "stream's own last evaluation on the same episodes.\n\n| Method | evaluation";
  for (std::size_t i = 0; i < T; ++i) md << " | " << i + 1;
  md << " | Avg. |\n|---|---";
  for (std::size_t i = 0; i <= T; ++i) md << "|---";
  md << "|\n";
  for (const auto& kv : by_method) {
    for (int stream = 0; stream < 2; ++stream) {
      md << "| " << kv.first << " | " << (stream ? "the stream's" : "this one");
      for (std::size_t i = 0; i <= T; ++i) {
        std::vector<double> v;
        for (const FinalEval* e : kv.second) {
          const std::vector<double>& row = stream ? e->stream_success : e->success;
          v.push_back(i < T ? row[i] : std::accumulate(row.begin(), row.end(), 0.0) / static_cast<double>(T));
        }
        md << " | " << pct_ms(detail::mean_std(v));
      }
      md << " |\n";
    }
  }
  return md.str();
}

// One seed's task order and its tasks' demonstrations, collected once on first use and shared
// by every method (and worker thread) of that seed.
class SeedData {
 public:
  SeedData(std::uint64_t seed, std::vector<std::string> order, const Preset& p, const PolicyConfig& pc,
           AuxTargets aux = AuxTargets::Objects)
      : seed(seed), order(std::move(order)), preset_(p), pc_(pc), aux_(aux), data_(this->order.size()),
        once_(this->order.size()) {}
  const TaskData<float>& task(Index t) {
    const std::size_t k = static_cast<std::size_t>(t);
    std::call_once(once_[k], [&] {
      const sim::EnvOptions eo = env_options(pc_, preset_.layout, preset_.drawer_approach, preset_.scenes);
      data_[k] = std::make_unique<TaskData<float>>(collect_task_data(order[k], preset_.demos_per_task,
                                                                     stream_demo_seed(seed, static_cast<std::uint64_t>(t)),
                                                                     pc_.horizon, eo, t, true, nullptr, aux_));
    });
    return *data_[k];
  }
  const std::uint64_t seed;
  const std::vector<std::string> order;

 private:
  Preset preset_;
  PolicyConfig pc_;
  AuxTargets aux_;  // the samples' auxiliary targets (--object-loss-targets)
  std::vector<std::unique_ptr<TaskData<float>>> data_;
  std::deque<std::once_flag> once_;
};

struct RunOptions {
  Preset preset;
  PolicyConfig pc;
  WordTokenizer vocab;
  std::string backbone, out;
  bool resume = false, paraphrases = false;
  bool parallel = false;  // several runs print at once: whole progress lines instead of '\r' updates
  // evaluate finished runs' final policies again (temperature, replan and episodes of this call)
  // instead of training; written to <run>/final_eval/<final_eval_label>.json
  bool final_eval = false;
  RunSettings want;  // the settings this call asks for (its options; run_settings.hpp)
  int eval_batch = 16;  // episodes of one evaluation in lock-step (no effect on results)
  // --data-parallel: the ranks that train every run together (nullptr: this process alone)
  std::shared_ptr<Communicator> comm;
  bool writer = true;  // this process writes the run's files (rank 0 of a data-parallel group)
};

// The name of a final evaluation's settings, e.g. "temperature1_replan8_episodes50".
std::string final_eval_label(double temperature, int replan, int episodes) {
  char b[96];
  std::snprintf(b, sizeof b, "temperature%g_replan%d_episodes%d", temperature, replan, episodes);
  return b;
}

// The folder of a run under <out>/runs.
std::string run_name(const std::string& method, std::uint64_t seed) { return method + "_seed" + std::to_string(seed); }

// What a run of `method` with these options trains with, and the settings its run.json records
// (the record's seed, order and results left empty).
struct StreamSetup {
  LearnerConfig lc;
  MethodSpec spec;
  PolicyConfig mpc;
  int steps_task = 0;  // training steps of each stage (joint_offline: of its one stage)
  RunResult record;
};
StreamSetup stream_setup(const std::string& method, const RunOptions& o, Index T) {
  const Preset& P = o.preset;
  const RunSettings& w = o.want;
  StreamSetup st;
  LearnerConfig& lc = st.lc;
  lc.batch_current = P.batch;
  lc.batch_replay = P.batch;
  lc.lr_short = w.lr_short;
  lc.lr_long = w.lr_long;
  lc.lr_gate = w.lr_gate;
  lc.ema_decay = w.ema_decay;
  lc.ema_warmup = w.ema_warmup;
  lc.aux_weight = w.object_loss;
  lc.lr_lora = w.lr_lora;
  lc.micro_batches = w.micro_batches;
  if (w.augment) lc.augment = ImageAugmentation::standard(o.pc.image_size);
  MethodSpec& spec = st.spec;
  spec = method_spec(method);
  // the paper's L_dist is a squared L2 norm over the chunk; the learner takes the element mean
  if (w.distill_reduction == "sum") lc.beta *= static_cast<double>(o.pc.horizon * o.pc.action_dim);
  if (w.train_decoder) {
    spec.adapter = AdapterKind::None;
    spec.train_decoder = true;
  }
  // joint_offline trains one stage on every task's data and is evaluated once, after it
  const int steps_task = stage_steps(spec, P, T);
  st.steps_task = steps_task;
  const bool decay = w.lr_decay == "cosine";
  LVLA_CHECK(!decay || steps_task > lc.warmup_steps, "--lr-decay cosine: ", method, " trains ", steps_task,
             " steps per task, no more than the ", lc.warmup_steps, " warm-up steps, so there is nothing to decay; "
             "pass more --steps or leave --lr-decay out");
  if (decay) lc.lr_decay_steps = steps_task;
  PolicyConfig& mpc = st.mpc;
  mpc = o.pc;  // atomic_vla opens one LoRA expert per task: one for every task of the stream
  if (spec.adapter == AdapterKind::Experts) mpc.adapter.max_experts = std::max(mpc.adapter.max_experts, T);
  mpc.gate_pool = gate_pool_from_name(w.gate_pool);
  RunResult& r = st.record;
  r.method = method;
  RunSettings& rs = r.settings;
  rs = w;  // what the options asked for, then what the preset, the backbone and the method make of it
  rs.layout = sim::layout_spread_name(P.layout);
  rs.drawer_approach = sim::drawer_approach_name(P.drawer_approach);
  rs.state = sim::state_layout_name(sim::state_layout_for_dim(static_cast<long>(mpc.state_dim)));
  rs.lora_rank = mpc.adapter.lora.rank;
  rs.adapt_prefix = mpc.adapt_prefix;
  rs.train_decoder = spec.train_decoder;
  rs.lr_decay_steps = lc.lr_decay_steps;
  rs.replan = P.replan;
  rs.eval_episodes = P.eval_episodes;
  rs.final_episodes = P.final_episodes;
  rs.steps_per_stage = steps_task;
  rs.demos = P.demos_per_task;
  rs.batch = P.batch;
  r.acc = AccuracyMatrix(T);
  return st;
}

// The first setting in which a run differs from what this call would run for its method (empty:
// none; see run_settings.hpp). `sampler` false leaves out the evaluation's settings
// (--temperature, --replan, --eval-episodes), which --final-eval may change. Behind both
// --resume's refusals and the folder's tables.
std::string settings_difference(const RunResult& r, const RunResult& want, bool sampler = true) {
  const MethodSpec spec = method_spec(r.method);
  return first_difference(r.settings, want.settings, sampler, spec.adapter == AdapterKind::DualLora,
                          spec.distill != DistillKind::None);
}

// Adds to `finished` (this call's runs, per method) every other finished run in <out>/runs that
// has the settings this call would run its method with, so that the folder's tables, CSV and
// summary cover every seed run into it (e.g. one process per seed), and says which runs it left
// out and why. A run.json that cannot be read is left out with its error, not fatal.
void add_folder_runs(const std::string& out, std::map<std::string, std::vector<RunResult>>& finished,
                     const RunOptions& o, Index T) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::path(out) / "runs";
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return;
  std::set<std::string> have;
  for (const auto& kv : finished)
    for (const RunResult& r : kv.second) have.insert(run_name(r.method, r.seed));
  std::vector<fs::path> dirs;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.is_directory()) dirs.push_back(e.path());
  std::sort(dirs.begin(), dirs.end());
  std::vector<std::string> added, left_out;
  for (const fs::path& p : dirs) {
    const std::string name = p.filename().string();
    if (have.count(name)) continue;
    const fs::path file = p / "run.json";
    if (!fs::exists(file)) {
      left_out.push_back(name + " (no run.json)");
      continue;
    }
    try {
      std::ifstream f(file);
      nlohmann::json j;
      f >> j;
      const std::size_t tasks = j.at("order").size();
      if (tasks != static_cast<std::size_t>(T)) {
        left_out.push_back(name + " (" + std::to_string(tasks) + " tasks, this call " + std::to_string(T) + ")");
        continue;
      }
      RunResult r = run_from_json(j, T);
      if (r.completed != T) {
        left_out.push_back(name + " (unfinished: " + std::to_string(r.completed) + " of " + std::to_string(T) +
                           " tasks; --resume finishes it)");
        continue;
      }
      const std::string diff = settings_difference(r, stream_setup(r.method, o, T).record);
      if (!diff.empty()) {
        left_out.push_back(name + " (" + diff + ")");
        continue;
      }
      added.push_back(name);
      finished[r.method].push_back(std::move(r));
    } catch (const std::exception& e) {
      left_out.push_back(name + " (unreadable " + file.string() + ": " + e.what() + ")");
    }
  }
  for (auto& kv : finished)
    std::sort(kv.second.begin(), kv.second.end(), [](const RunResult& a, const RunResult& b) { return a.seed < b.seed; });
  auto list = [](const std::vector<std::string>& v) {
    std::string s;
    for (const std::string& x : v) s += (s.empty() ? "" : ", ") + x;
    return s;
  };
  if (!added.empty())
    std::printf("lvla_lifelong: the tables also cover %zu other run(s) in %s with these settings (earlier calls', or other ranks'): %s\n", added.size(),
                dir.string().c_str(), list(added).c_str());
  if (!left_out.empty())
    std::printf("lvla_lifelong: left out of the tables: %s\n", list(left_out).c_str());
}

// Runs (or resumes) one method's whole stream for one seed, writing its run.json after every
// task; the final learner is handed back in `learner` (for the rollout video: `want_final` makes
// a finished stream that is resumed load its final policy even when nothing is left to evaluate).
RunResult run_stream(const std::string& method, SeedData& sd, const RunOptions& o, bool want_final,
                     std::unique_ptr<PolicyLearner<float>>& learner, FinalEval* final_eval = nullptr) {
  const Preset& P = o.preset;
  const PolicyConfig& pc = o.pc;
  const std::uint64_t seed = sd.seed;
  const std::vector<std::string>& order = sd.order;
  const Index T = static_cast<Index>(order.size());
  const std::string tag = "[" + method + " seed " + std::to_string(seed) + "]";
  const std::string run_dir = o.out + "/runs/" + run_name(method, seed);
  const std::string run_file = run_dir + "/run.json";
  const StreamSetup setup = stream_setup(method, o, T);
  LearnerConfig lc = setup.lc;
  lc.seed = seed;
  const MethodSpec& spec = setup.spec;
  const PolicyConfig& mpc = setup.mpc;
  const Index stages = spec.offline ? 1 : T;
  const int steps_task = setup.steps_task;
  learner = std::make_unique<PolicyLearner<float>>(spec, mpc, o.vocab, lc, o.backbone);
  if (o.comm) learner->set_communicator(o.comm);
  RunResult r = setup.record;
  r.seed = seed;
  r.order = order;
  LVLA_CHECK(!o.final_eval || std::filesystem::exists(run_file), "--final-eval: ", run_file,
             " not found: run the stream first (the same command without --final-eval), or pass its --out");
  const bool any_state = std::filesystem::exists(run_dir + "/state");
  if (o.resume && (std::filesystem::exists(run_file) || any_state)) {
    for (const std::string& dir : {run_dir, run_dir + "/state"})
      for (const std::string& name : o.writer ? remove_stale_temporaries(dir) : std::vector<std::string>{})
        std::printf("%s removed %s/%s, a temporary file of an interrupted process\n", tag.c_str(), dir.c_str(), name.c_str());
    // The newest complete snapshot decides where the stream stands; its run record is the one
    // written with it. run.json beside it is a copy written afterwards (and may hold what was
    // evaluated after the stream): it is used when it agrees with the snapshot.
    const int snap = latest_snapshot(run_dir, T, tag);
    bool top_stale = false;  // run.json is behind the snapshot (interrupted in between): rewritten below
    if (snap > 0) {
      r = read_run_record(snapshot_dir(run_dir, snap) + "/run.json", T);
      LVLA_CHECK(r.completed == snap, "--resume: the snapshot ", snapshot_dir(run_dir, snap), " records ", r.completed,
                 " finished tasks");
      if (std::filesystem::exists(run_file)) {
        try {
          RunResult top = read_run_record(run_file, T);
          if (top.completed == r.completed) r = std::move(top);
          else top_stale = true;
        } catch (const Error& e) {
          std::printf("%s note: %s; using the snapshot's copy\n", tag.c_str(), e.what());
          top_stale = true;
        }
      } else {
        top_stale = true;
      }
    } else if (std::filesystem::exists(run_file)) {
      r = read_run_record(run_file, T);
      if (r.completed > 0 && r.completed < T) {
        std::printf("%s note: %s says %d tasks are finished but no complete snapshot of them is left; "
                    "the stream starts over\n", tag.c_str(), run_file.c_str(), r.completed);
        RunResult fresh = setup.record;
        fresh.seed = seed;
        fresh.order = order;
        fresh.settings = r.settings;  // still checked below
        r = fresh;
      }
    }
    LVLA_CHECK(r.order == order, "--resume: ", run_file, " was run with another task order");
    // (the evaluation's settings may differ only for --final-eval, which exists to try other
    // sampler settings on the same policy)
    const std::string diff = settings_difference(r, setup.record, !o.final_eval);
    // (a difference that goes once the sampler's settings are left out is one of theirs)
    const bool sampler_diff = !diff.empty() && settings_difference(r, setup.record, false).empty();
    LVLA_CHECK(diff.empty(), "--resume: ", run_file, " was run with ", diff, "; pass the same or another --out",
               sampler_diff ? " (or --final-eval to evaluate its final policy with other settings)" : "");
    // The state is saved after every task, the last included, so it also restores the evaluation
    // sampler: what a finished stream evaluates now equals what the uninterrupted run would have.
    // A finished stream loads it only when something is left to evaluate.
    const bool finished = r.completed == T;
    LVLA_CHECK(!o.final_eval || finished, "--final-eval: ", run_file, " has finished ", r.completed, " of ", T,
               " tasks; finish the stream with --resume first");
    const std::string final_policy = run_dir + "/final_policy.safetensors";
    const bool need_final_file = finished && !std::filesystem::exists(final_policy);
    if (r.completed > 0 &&
        (!finished || want_final || o.final_eval || need_final_file || (o.paraphrases && r.paraphrase_success.empty()))) {
      LVLA_CHECK(snap == r.completed, "--resume: ", run_dir, " holds no complete snapshot after task ", r.completed,
                 " (written by an older version, or damaged); run the stream again into another --out");
      learner->load_state(snapshot_dir(run_dir, snap));
      LVLA_CHECK(learner->tasks_done() == (finished ? stages : r.completed), "--resume: the snapshot ",
                 snapshot_dir(run_dir, snap), " holds ", learner->tasks_done(), " finished stages, its run record ",
                 r.completed, " tasks");
      if (need_final_file && o.writer) learner->policy().save(final_policy);  // interrupted between the snapshot and its copy
    }
    if (top_stale && o.writer) write_text_atomic(run_file, run_json(r).dump(2));
    if (!o.final_eval) {
      // a Joint learner trains on the finished tasks' data again; a finished stream trains no
      // more (its tables, paraphrases or video need the policy only), so no data is collected
      if (!finished)
        for (int t = 0; t < r.completed; ++t) learner->restore_seen_task(sd.task(t));
      std::printf("%s resuming after task %d/%lld\n", tag.c_str(), r.completed, static_cast<long long>(T));
    }
  }
  if (o.comm && o.comm->size() > 1) {
    // a data-parallel group must stand at the same place of the same run: a rank that read
    // another folder (or an older copy of it) would train on, all-reducing with the others
    double mine[3] = {static_cast<double>(r.completed), static_cast<double>(learner->tasks_done()), 0.0};
    for (const auto& g : learner->policy().params().groups()) mine[2] += g.value.template cast<double>().sum();
    double all[3] = {mine[0], mine[1], mine[2]};
    o.comm->sum(all, 3);
    const double n = static_cast<double>(o.comm->size());
    LVLA_CHECK(all[0] == n * mine[0] && all[1] == n * mine[1] &&
                   std::abs(all[2] - n * mine[2]) <= 1e-9 * (1.0 + std::abs(n * mine[2])),
               tag, " --data-parallel: the ranks do not hold the same state of the run (this rank: ", r.completed,
               " tasks done); every rank must see the same --out folder, the run's snapshot included");
  }
  const int every = o.parallel ? std::clamp(steps_task / 4, 50, 2000) : 50;
  PolicyLearner<float>& L = *learner;
  L.policy().set_sampling_temperature(o.want.temperature);  // an inference setting: checkpoints do not hold it
  // the stream's evaluations: its seeded episodes, the tied gate's oracle (pipeline.hpp)
  StreamEvaluator evaluator(L.policy(), spec.gate_tied_to_replay, order, P, pc, o.eval_batch, seed, o.comm.get());
  if (o.final_eval) {
    // The same episodes (seeds) as the stream's evaluations, with the same samplers (seeded by
    // the run's seed and each episode's), so the two rows are paired: with the stream's own
    // settings this reproduces its last row exactly, at any temperature.
    LVLA_CHECK(final_eval != nullptr, "run_stream: --final-eval needs somewhere to put its results");
    FinalEval& fe = *final_eval;
    fe.method = method;
    fe.seed = seed;
    const auto t0 = std::chrono::steady_clock::now();
    const std::vector<std::vector<bool>> outcomes = evaluator.seen(T, P.final_episodes);
    fe.success = success_fractions(outcomes);
    for (Index i = 0; i < T; ++i) {
      fe.stream_success.push_back(r.acc.at(T - 1, i));
      std::printf("%s%s final evaluation: task %lld/%lld %-42s %s%%", o.parallel ? "" : "\r", tag.c_str(),
                  static_cast<long long>(i + 1), static_cast<long long>(T), order[static_cast<std::size_t>(i)].c_str(),
                  pct(fe.success[static_cast<std::size_t>(i)]).c_str());
      std::printf(o.parallel ? "\n" : "   ");
      std::fflush(stdout);
    }
    fe.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (!o.parallel) std::printf("\n");
    const std::string label = final_eval_label(o.want.temperature, P.replan, P.final_episodes);
    nlohmann::json j;
    j["method"] = method;
    j["seed"] = seed;
    j["order"] = order;
    j["temperature"] = o.want.temperature;
    j["replan"] = P.replan;
    j["episodes"] = P.final_episodes;
    j["success"] = fe.success;
    j["episode_success"] = outcome_strings(outcomes);
    j["sr"] = std::accumulate(fe.success.begin(), fe.success.end(), 0.0) / static_cast<double>(T);
    j["stream"] = {{"temperature", r.settings.temperature}, {"replan", r.settings.replan}, {"final_success", fe.stream_success},
                   {"sr", run_metrics(r).sr}};
    j["eval_seconds"] = fe.seconds;
    std::filesystem::create_directories(run_dir + "/final_eval");
    const std::string file = run_dir + "/final_eval/" + label + ".json";
    write_text_atomic(file, j.dump(2));
    std::string line = tag + " final evaluation (" + label + "):";
    for (double v : fe.success) line += " " + pct(v);
    line += "  SR " + pct(j["sr"].get<double>()) + "%, the stream's " + pct(j["stream"]["sr"].get<double>()) + "% (" + file + ")\n";
    std::fputs(line.c_str(), stdout);
    if (o.want.temperature == r.settings.temperature && P.replan == r.settings.replan) {
      // the stream's own settings and per-episode samplers: a check of the checkpoint and the
      // simulator (older runs did not record their episodes: only a match says anything there)
      if (fe.success == fe.stream_success) std::printf("%s at the stream's own settings: reproduces its last evaluation\n", tag.c_str());
      else if (P.final_episodes == r.settings.final_episodes) std::printf("%s note: at the stream's own settings the success differs from its last evaluation "
                       "(the simulator or the checkpoint changed, or the run predates per-episode samplers)\n", tag.c_str());
    }
    std::fflush(stdout);
    return r;
  }
  // joint_offline's one stage stands in the place of the stream's last: it fills the final row
  for (Index t = spec.offline && r.completed < T ? T - 1 : r.completed; t < T; ++t) {
    const std::string stage_name = spec.offline ? "all " + std::to_string(T) + " tasks"
                                                : "task " + std::to_string(t + 1) + "/" + std::to_string(T) + " " +
                                                      order[static_cast<std::size_t>(t)];
    // the gate's mean alpha on current / replay rows over the progress window
    double a_win[2] = {0, 0};
    long a_wn[2] = {0, 0};
    StageHooks hooks;
    hooks.step = [&](const StageStep& st) {
      for (const auto& ar : *st.alphas) {
        a_win[ar.second ? 1 : 0] += ar.first;
        ++a_wn[ar.second ? 1 : 0];
      }
      if (st.step % every != 0 && st.step != st.steps) return;
      std::string gate;
      if (a_wn[0] + a_wn[1] > 0) {
        char b[64];
        if (a_wn[1]) std::snprintf(b, sizeof b, "  alpha cur %.2f rep %.2f", a_win[0] / std::max(1L, a_wn[0]), a_win[1] / a_wn[1]);
        else std::snprintf(b, sizeof b, "  alpha cur %.2f rep -", a_win[0] / std::max(1L, a_wn[0]));
        gate = b;
      }
      a_win[0] = a_win[1] = 0;
      a_wn[0] = a_wn[1] = 0;
      if (setup.lc.aux_weight > 0) {
        char b[40];
        std::snprintf(b, sizeof b, "  %s %.3f", o.want.object_loss_targets.c_str(), st.avg_aux);  // e.g. "objects"
        gate += b;
      }
      std::printf("%s%s %-53s step %4d/%d loss %.4f%s  ETA %s %s%s", o.parallel ? "" : "\r", tag.c_str(),
                  stage_name.c_str(), st.step, st.steps, st.avg_loss, gate.c_str(), spec.offline ? "training" : "task",
                  format_duration(st.seconds / st.step * (st.steps - st.step)).c_str(), o.parallel ? "\n" : "   ");
      std::fflush(stdout);
    };
    hooks.trained = [&](const StageResult& sr) {
      if (sr.gate_alpha.empty()) return;
      std::string gl = tag + " gate alpha per task:";
      for (double a : sr.gate_alpha) {
        char b[16];
        std::snprintf(b, sizeof b, " %.3f", a);
        gl += b;
      }
      if (!o.parallel) std::printf("\n");
      std::fputs((gl + "\n").c_str(), stdout);
    };
    const StageResult sr = run_stage(L, spec, t, T, steps_task, [&](Index i) -> const TaskData<float>& { return sd.task(i); },
                                     evaluator, P, hooks);
    if (!sr.gate_alpha.empty()) {
      r.gate_alpha.push_back(sr.gate_alpha);
      r.gate_train_alpha.push_back({sr.train_alpha_current, sr.train_alpha_replay});
    }
    if (!o.parallel) std::printf("\n");
    for (Index i = 0; i <= t; ++i) r.acc.set(t, i, sr.success[static_cast<std::size_t>(i)]);
    if (t + 1 == T) r.final_outcomes = outcome_strings(sr.outcomes);
    std::string line = tag + (spec.offline ? std::string(" after training on all tasks") : " after task " + std::to_string(t + 1)) + ": success";
    for (Index i = 0; i <= t; ++i) line += " " + pct(r.acc.at(t, i));
    line += "  (train " + format_duration(sr.train_seconds) + ", eval " + format_duration(sr.eval_seconds) + ")\n";
    std::fputs(line.c_str(), stdout);
    std::fflush(stdout);
    r.train_seconds.push_back(sr.train_seconds);
    r.eval_seconds.push_back(sr.eval_seconds);
    r.replay_bytes.push_back(sr.replay_bytes);
    r.trainable = L.trainable_parameters();
    r.completed = static_cast<int>(t + 1);
    // one snapshot per finished task, the run record inside it: it appears whole or not at all
    if (o.writer) {
      const std::string record = run_json(r).dump(2);
      L.save_state(snapshot_dir(run_dir, r.completed), {{"run.json", record}});
      prune_snapshots(run_dir, r.completed);
      if (t + 1 == T) L.policy().save(run_dir + "/final_policy.safetensors");  // before run.json says 'finished'
      write_text_atomic(run_file, record);
    }
  }
  if (o.paraphrases && r.paraphrase_success.empty()) {
    for (Index i = 0; i < T; ++i) {
      const sim::Task& task = sim::find_task(order[static_cast<std::size_t>(i)]);
      double sr = 0;
      const int variants = static_cast<int>(task.paraphrases.size());
      for (int v = 1; v <= variants; ++v) {
        sim::EnvOptions eo = env_options(pc, P.layout, sim::DrawerApproach::Gap, P.scenes);
        eo.instruction_variant = v;
        sr += evaluate_task(evaluator.act(), task.name, P.eval_episodes, 700000 + 1000 * static_cast<std::uint64_t>(i), eo,
                            evaluator.options(), o.comm.get()) / variants;
      }
      r.paraphrase_success.push_back(sr);
    }
    if (o.writer) write_text_atomic(run_file, run_json(r).dump(2));
  }
  const MetricsReport m = run_metrics(r);
  std::printf("%s SR %.1f%%  FOR %s%%  (%s)\n", tag.c_str(), 100 * m.sr, pct(m.avg_forgetting).c_str(), run_file.c_str());
  std::fflush(stdout);
  return r;
}

}  // namespace

int main(int argc, char** argv) {
  const std::unique_ptr<Ranks> job_ptr = start_ranks(argc, argv, "lvla_lifelong");  // mpirun -n N's ranks, or one process
  if (!job_ptr) return 2;
  Ranks& job = *job_ptr;
  std::string methods_arg = "lifelong_vla,er,sft";
  std::string preset_name = "small";
  std::string backbone = "data/backbone.safetensors";
  std::string out = "results/small";
  std::vector<long long> seed_args{0};
  std::string order_arg = "canonical", orders_arg;
  // the overrides: 0 (not given) keeps the preset's value; a given value must be >= 1
  int demos = 0, steps = 0, offline_steps = 0, eval_episodes = 0, final_episodes = 0, tasks_limit = 0, jobs = 1,
      replan = 0, eval_batch = 16;
  int threads = 0;
  bool final_eval = false, resume = false, paraphrases = false, data_parallel_flag = false;
  RunSettings want;  // every setting that changes results: its options come from run_settings.hpp
  std::string video_task, video_method;
  CLI::App app{"Run the LifelongVLA 10-task stream on the bundled xArm simulator for a set of methods"};
  std::string all;
  for (const std::string& m : method_names()) all += (all.empty() ? "" : ", ") + m;
  // A later value overrides an earlier one, so scripts/main.sh's defaults can be overridden.
  const auto last = CLI::MultiOptionPolicy::TakeLast;
  app.add_option("--methods", methods_arg, "comma-separated methods: " + all + " (or 'all')")->multi_option_policy(last);
  app.add_option("--preset", preset_name, "small (default: minutes per method), paper (50 demos, 50 episodes), tiny (smoke test)")->multi_option_policy(last);
  app.add_option("--backbone", backbone, "pretrained backbone checkpoint (from lvla_pretrain)")->multi_option_policy(last);
  app.add_option("--out", out, "results directory")->multi_option_policy(last);
  app.add_option("--seeds", seed_args, "seeds, integers >= 0, space- or comma-separated (--seeds 0 1 2 or --seeds "
                 "0,1,2; several give mean and standard deviation)")
      ->delimiter(',')
      ->check(CLI::Range(0LL, (1LL << 53)));
  app.add_option("--order", order_arg, "task order: canonical, reverse, or shuffle (per seed)")
      ->check(CLI::IsMember({"canonical", "reverse", "shuffle"}));
  app.add_option("--orders", orders_arg, "several task orders in one call, comma-separated (e.g. canonical,reverse,shuffle): "
                 "each order's runs and tables go to <out>/<order>/ (instead of --order)");
  add_run_setting_options(app, want);
  app.add_option("--demos", demos, "override: demonstrations per task")->check(CLI::Range(1, 1 << 30));
  app.add_option("--steps", steps, "override: training steps per task")->check(CLI::Range(1, 1 << 30));
  app.add_option("--offline-steps", offline_steps, "override: joint_offline's training steps (default: 2 x tasks x the "
                 "steps per task; the paper preset's 40,000 are the paper's Joint steps)")->check(CLI::Range(1, 1 << 30));
  app.add_option("--eval-episodes", eval_episodes, "override: closed-loop episodes per task at every evaluation but the "
                 "last (small preset 5, paper 50)")->check(CLI::Range(1, 1 << 30));
  app.add_option("--final-episodes", final_episodes, "override: closed-loop episodes per task at the last evaluation, "
                 "whose row gives SR (small preset 25: a standard error of at most 3.2 points; paper 50); at least "
                 "--eval-episodes (default: the larger of the two)")->check(CLI::Range(1, 1 << 30));
  app.add_option("--tasks", tasks_limit, "use only the first N tasks of the order (0: all 10)")->check(CLI::NonNegativeNumber);
  app.add_option("--jobs", jobs, "runs (method x seed) trained at once, sharing the cores; results do not depend on it")
      ->check(CLI::PositiveNumber)->multi_option_policy(last);
  app.add_option("--replan", replan, "override: actions executed from each predicted chunk before the policy is "
                 "queried again at evaluation (1 to the chunk length; the presets' 4)")->check(CLI::PositiveNumber);
  app.add_option("--threads", threads, "threads of each run's kernels (default: OMP_NUM_THREADS if set, else the machine's "
                 "cores divided by this call's runs in progress, so the last run gets them all; fix it when other processes share the "
                 "cores, or the threads outnumber them and every step waits); results do not depend on it")->check(CLI::Range(1, 256));
  app.add_option("--eval-batch", eval_batch, "episodes of one evaluation that advance in lock-step with one batched policy "
                 "call (1: one after another); results do not depend on it")->check(CLI::Range(1, 1024));
  app.add_flag("--resume", resume, "continue interrupted runs from their last completed task");
  app.add_flag("--final-eval", final_eval, "no training: evaluate the final policy of the finished runs in --out again "
               "with this call's --temperature, --replan and --final-episodes (the stream's episodes), writing "
               "<run>/final_eval/<settings>.json and final_eval_<settings>.md; the other options must match the runs'");
  app.add_flag("--paraphrases", paraphrases, "also evaluate the final policy with paraphrased instructions");
  app.add_flag("--data-parallel", data_parallel_flag, "under mpirun -n N: the N ranks train every run together, each "
               "computing one slice of each batch (one all-reduce per parameter group), and share its evaluation "
               "episodes; the results are bit for bit those of one process with --micro-batches N (N = 2; to rounding "
               "for more). Without it, mpirun -n N spreads the runs over the ranks (docs/distributed.md)");
  app.add_option("--video-task", video_task, "save a rollout video (PNG frames, mp4 with ffmpeg) of this task after the stream")->multi_option_policy(last);
  app.add_option("--video-method", video_method, "method whose final policy the video shows (default: the first)");
  CLI11_PARSE(app, argc, argv);

  try {
    const std::vector<std::uint64_t> seeds(seed_args.begin(), seed_args.end());
    // the task orders: --order's one (runs in --out) or --orders' several (each in <out>/<order>)
    LVLA_CHECK(orders_arg.empty() || app.get_option("--order")->count() == 0, "--order and --orders: pass one of them");
    std::vector<std::string> orders;
    {
      std::stringstream ss(orders_arg.empty() ? order_arg : orders_arg);
      for (std::string o; std::getline(ss, o, ',');) {
        if (o.empty()) continue;
        LVLA_CHECK(o == "canonical" || o == "reverse" || o == "shuffle", "--orders: '", o,
                   "' is not a task order (canonical, reverse, shuffle)");
        LVLA_CHECK(std::find(orders.begin(), orders.end(), o) == orders.end(), "--orders: '", o, "' is given twice");
        orders.push_back(o);
      }
    }
    LVLA_CHECK(!orders.empty(), "--orders: no order given (canonical, reverse, shuffle)");
    const bool order_folders = !orders_arg.empty();
    auto order_out = [&](std::size_t oi) { return order_folders ? out + "/" + orders[oi] : out; };
    std::set<std::uint64_t> distinct(seeds.begin(), seeds.end());
    LVLA_CHECK(!seeds.empty() && distinct.size() == seeds.size(), "--seeds: give each seed once (got ", seeds.size(),
               " values, ", distinct.size(), " distinct)");
    Preset P = preset(preset_name);
    if (demos) P.demos_per_task = demos;
    if (steps) P.steps_per_task = steps;
    if (offline_steps) P.joint_offline_steps = offline_steps;
    if (eval_episodes) P.eval_episodes = eval_episodes;
    // the last row's episodes start with the others': never fewer (a --final-eval's own count
    // may also come from --eval-episodes, as before --final-episodes existed)
    if (final_episodes) P.final_episodes = final_episodes;
    else if (final_eval && eval_episodes) P.final_episodes = eval_episodes;
    else P.final_episodes = std::max(P.final_episodes, P.eval_episodes);
    LVLA_CHECK(final_eval || P.final_episodes >= P.eval_episodes, "--final-episodes (", P.final_episodes,
               ") must be at least --eval-episodes (", P.eval_episodes, "): the last evaluation's episodes start with "
               "the earlier ones'");
    if (replan) P.replan = replan;
    P.layout = sim::layout_spread_from_name(want.layout);
    P.drawer_approach = sim::drawer_approach_from_name(want.drawer_approach);
    P.scenes = sim::scene_set_from_name(want.scenes);
    std::vector<std::string> methods;
    if (methods_arg == "all") methods = method_names();
    else {
      std::stringstream ss(methods_arg);
      for (std::string m; std::getline(ss, m, ',');)
        if (!m.empty()) methods.push_back((method_spec(m), m));  // validates the name
    }
    LVLA_CHECK(!methods.empty(), "--methods: no method given");
    // Under mpirun -n N: a sweep (the runs spread over the ranks) or, with --data-parallel, every
    // run on all ranks together (docs/distributed.md)
    const bool data_parallel = data_parallel_flag && job.size() > 1;
    const bool sweep = job.size() > 1 && !data_parallel;
    if (data_parallel_flag && job.size() == 1)
      std::printf("lvla_lifelong: note: --data-parallel in one process (not started by mpirun -n N with N > 1) "
                  "changes nothing\n");
    LVLA_CHECK(!data_parallel || jobs == 1, "--data-parallel: the ranks train one run at a time, together; leave --jobs "
               "out (without --data-parallel, mpirun spreads the runs over the ranks instead)");
    LVLA_CHECK(job.size() == 1 || !final_eval, "--final-eval evaluates in one process: run it without mpirun");
    LVLA_CHECK(job.size() == 1 || video_task.empty(), "--video-task renders in one process: make the video without "
               "mpirun (with --resume, a finished run only loads its final policy)");
    if (data_parallel) {
      if (want.micro_batches == 1) want.micro_batches = job.size();
      LVLA_CHECK(want.micro_batches == job.size(), "--data-parallel on ", job.size(), " ranks computes ", job.size(),
                 " slices of each batch, and --micro-batches ", want.micro_batches, " asks for another number: leave "
                 "--micro-batches out or pass ", job.size());
      job.quiet_unless_first();  // rank 0 reports (the ranks hold the same run)
    }
    LVLA_CHECK(want.micro_batches <= P.batch, data_parallel ? "--data-parallel on " + std::to_string(job.size()) +
               " ranks" : "--micro-batches " + std::to_string(want.micro_batches), " cuts each batch into ", want.micro_batches,
               " slices, more than the preset's ", P.batch, " current samples per step: every slice needs one; use fewer ",
               data_parallel ? "ranks" : "slices");
    for (const std::string& m : methods)
      LVLA_CHECK(want.micro_batches == 1 || !method_spec(m).info_nce, m, "'s InfoNCE anchor contrasts the rows of the "
                 "whole batch, which slices of it do not see: run it without --micro-batches",
                 data_parallel ? " and --data-parallel" : "");
    LVLA_CHECK(offline_steps == 0 || std::find(methods.begin(), methods.end(), "joint_offline") != methods.end(),
               "--offline-steps sets joint_offline's training: add joint_offline to --methods, or leave it out");
    LVLA_CHECK(want.object_loss_targets == "objects" || want.object_loss > 0, "--object-loss-targets sets what the "
               "object loss regresses: pass --object-loss W (e.g. 0.1) too");
    LVLA_CHECK(!final_eval || !paraphrases, "--final-eval evaluates the canonical instructions: leave --paraphrases out");
    if (final_eval) resume = true;  // it reads the finished runs
    for (const std::string& m : methods)
      LVLA_CHECK(!want.train_decoder || m == "joint" || m == "joint_offline", "--train-decoder replaces Joint's "
                 "adapters by the whole decoder; ", m, " has no such variant: run it without --train-decoder");
    LVLA_CHECK(!want.train_decoder || want.lora_rank == 0, "--train-decoder trains no adapters: leave --lora-rank out");
    // --lr-lora is the single-LoRA / expert adapters' rate and the object-loss head's; with only
    // dual-LoRA, SFT or whole-decoder runs and no object loss it would change nothing
    LVLA_CHECK(app.get_option("--lr-lora")->count() == 0 || want.object_loss > 0 ||
                   (!want.train_decoder && std::any_of(methods.begin(), methods.end(), [](const std::string& m) {
                     const AdapterKind k = method_spec(m).adapter;
                     return k == AdapterKind::Lora || k == AdapterKind::Experts;
                   })),
               "--lr-lora sets the single-LoRA and expert adapters' rate (and the --object-loss head's); --methods ",
               methods_arg, want.train_decoder ? " with --train-decoder" : "", " trains none: the dual pathways' rates "
               "are --lr-short / --lr-long, SFT's and the decoder's the backbone rate; leave --lr-lora out");
    LVLA_CHECK(!want.ema_warmup || want.ema_decay > 0, "--ema-warmup warms up the weight average: pass --ema D (e.g. 0.99) too");
    LVLA_CHECK(std::filesystem::exists(backbone), "backbone checkpoint '", backbone,
               "' not found: run lvla_pretrain first (or pass --backbone)");
    const auto header = VlaPolicy<float>::read_checkpoint_header(backbone);
    PolicyConfig pc = header.first;
    {  // a backbone pretrained in other scenes is allowed (a transfer experiment), and said
      const Metadata meta = safetensors_load(backbone).metadata;
      const auto it = meta.find("lvla.pretrain.scenes");
      const std::string pre = it == meta.end() ? "single" : it->second;  // older backbones: the one tabletop
      if (pre != want.scenes)
        std::printf("lvla_lifelong: note: the backbone %s was pretrained with --scenes %s, this stream runs --scenes %s\n",
                    backbone.c_str(), pre.c_str(), want.scenes.c_str());
    }
    if (want.lora_rank > 0) {
      pc.adapter.lora.alpha *= static_cast<double>(want.lora_rank) / static_cast<double>(pc.adapter.lora.rank);
      pc.adapter.lora.rank = want.lora_rank;
    }
    if (want.adapt_prefix) pc.adapt_prefix = true;
    LVLA_CHECK(P.replan <= pc.horizon, "--replan ", P.replan, ": the policy predicts chunks of ", pc.horizon,
               " actions, so at most ", pc.horizon, " can be executed before it is queried again");
    const WordTokenizer& vocab = header.second;
    for (std::size_t oi = 0; oi < orders.size(); ++oi)
      LVLA_CHECK(!final_eval || std::filesystem::is_directory(order_out(oi)), "--final-eval: results directory '",
                 order_out(oi), "' not found: run the stream first, or pass its --out");
    prepare_output_dir(out);
    for (const std::string& name : job.rank() == 0 ? remove_stale_temporaries(out) : std::vector<std::string>{})
      std::printf("lvla_lifelong: removed %s/%s, a temporary file of an interrupted process\n", out.c_str(), name.c_str());
    std::printf("lvla_lifelong: preset %s (%d demos/task, %d steps/task, %d eval episodes/task, %d at the last "
                "evaluation, %s layouts, %s drawer approach, %s state), methods %s, %zu seed(s)\n",
                P.name.c_str(), P.demos_per_task, P.steps_per_task, P.eval_episodes, P.final_episodes,
                sim::layout_spread_name(P.layout),
                sim::drawer_approach_name(P.drawer_approach),
                sim::state_layout_name(sim::state_layout_for_dim(static_cast<long>(pc.state_dim))),
                methods_arg.c_str(), seeds.size());
    // Every (seed, method) run is independent (own learner, own seeded RNGs, seeded episodes), so
    // runs go to `jobs` worker threads and the results do not depend on how many there are.
    const auto t_all = std::chrono::steady_clock::now();
    std::vector<std::unique_ptr<SeedData>> seed_data;
    std::vector<std::size_t> seed_data_order;  // the order (index into orders) of each
    for (std::size_t oi = 0; oi < orders.size(); ++oi)
      for (std::uint64_t seed : seeds) {
        std::vector<std::string> order = sim::task_names(sim::TaskSuite::Lifelong);
        if (orders[oi] == "reverse") std::reverse(order.begin(), order.end());
        if (orders[oi] == "shuffle") {
          Rng orng(seed * 7919 + 1);
          orng.shuffle(order);
        }
        LVLA_CHECK(tasks_limit <= static_cast<int>(order.size()), "--tasks ", tasks_limit, ": the suite has ", order.size(),
                   " tasks (0: all of them)");
        if (tasks_limit > 0) order.resize(static_cast<std::size_t>(tasks_limit));
        seed_data.push_back(std::make_unique<SeedData>(seed, order, P, pc, aux_targets_from_name(want.object_loss_targets)));
        seed_data_order.push_back(oi);
      }
    struct Job {
      SeedData* sd;
      std::string method;
      bool keep_learner;
      std::size_t oi;  // its task order (orders[oi]; its folder order_out(oi))
    };
    std::vector<Job> work;
    for (std::size_t k = 0; k < seed_data.size(); ++k)
      for (const std::string& m : methods)
        work.push_back({seed_data[k].get(), m,
                        !video_task.empty() && k + 1 == seed_data.size() &&
                            (video_method.empty() ? m == methods.front() : m == video_method),
                        seed_data_order[k]});
    // Longest runs first, so that the last run to finish does not start late: a rough cost from
    // the method (steps, and a backbone backward). Results do not depend on the order.
    auto cost = [&](const std::string& m) {
      const MethodSpec ms = method_spec(m);
      const double steps = ms.joint || ms.offline ? P.joint_steps_factor : 1.0;
      return steps * (ms.train_backbone ? 1.3 : 1.0);
    };
    std::stable_sort(work.begin(), work.end(), [&](const Job& a, const Job& b) { return cost(a.method) > cost(b.method); });
    // A sweep over N ranks: the runs still to do (with --resume, those whose run.json is not
    // finished), longest first, dealt out in turn; every rank computes the same deal, so no rank
    // coordinates (a coordinator would busy-wait on a core) and none sends anything until the end
    std::vector<std::vector<std::string>> dealt(static_cast<std::size_t>(job.size()));
    if (sweep) {
      // rank 0 decides which runs are finished (a finished run.json with this call's settings)
      // and tells the others, so that every rank deals from the same view of the folder even
      // while another rank's resumed runs already rewrite their records
      std::vector<double> finished_flag(work.size(), 0.0);
      if (job.rank() == 0 && resume) {
        for (std::size_t k = 0; k < work.size(); ++k) {
          const Job& j = work[k];
          const std::string file = order_out(j.oi) + "/runs/" + run_name(j.method, j.sd->seed) + "/run.json";
          if (!std::filesystem::exists(file)) continue;
          try {
            const Index T = static_cast<Index>(j.sd->order.size());
            const RunResult rec = read_run_record(file, T);
            RunOptions probe{P, pc, vocab, backbone, order_out(j.oi), resume, paraphrases, true, final_eval, want, eval_batch,
                             nullptr, true};
            const bool same = settings_difference(rec, stream_setup(j.method, probe, T).record).empty();
            // (a run with other settings stays pending: its rank refuses it as one process would)
            if (same && rec.completed == static_cast<int>(T) && (!paraphrases || !rec.paraphrase_success.empty()))
              finished_flag[k] = 1.0;
          } catch (const std::exception&) {
            // unreadable: its run_stream reports it
          }
        }
      }
      job.world()->sum(finished_flag.data(), finished_flag.size());
      std::vector<Job> pending, mine;
      for (std::size_t k = 0; k < work.size(); ++k)
        if (finished_flag[k] < 0.5) pending.push_back(work[k]);
      for (std::size_t i = 0; i < pending.size(); ++i) {
        const int r = static_cast<int>(i % static_cast<std::size_t>(job.size()));
        dealt[static_cast<std::size_t>(r)].push_back((order_folders ? orders[pending[i].oi] + "/" : std::string()) +
                                                     run_name(pending[i].method, pending[i].sd->seed));
        if (r == job.rank()) mine.push_back(pending[i]);
      }
      std::printf("lvla_lifelong: rank %d of %d: %zu of the %zu runs to do (%zu finished already)\n", job.rank(),
                  job.size(), mine.size(), pending.size(), work.size() - pending.size());
      work = std::move(mine);
    }
    const int workers = std::max(1, std::min<int>(jobs, std::max<int>(1, static_cast<int>(work.size()))));
    const int local = job.local_size();  // this job's processes on this host share its cores
    // Without --threads or OMP_NUM_THREADS the cores are shared by the runs in progress: when a
    // worker runs out of runs, the runs still going get its cores (results do not depend on it).
    const bool share_cores = threads <= 0 && std::getenv("OMP_NUM_THREADS") == nullptr;
    set_num_threads(threads > 0 ? threads : default_threads(workers * local));
    if (workers > 1) std::printf("lvla_lifelong: %zu runs on %d worker threads\n", work.size(), workers);
    if (num_threads() > 1) std::printf("lvla_lifelong: %d threads per run\n", num_threads());
    std::vector<RunOptions> ros;  // one per order: its folder
    for (std::size_t oi = 0; oi < orders.size(); ++oi) {
      ros.push_back(RunOptions{P, pc, vocab, backbone, order_out(oi), resume, paraphrases, workers > 1 || sweep, final_eval,
                               want, eval_batch, data_parallel ? job.world() : nullptr, !data_parallel || job.rank() == 0});
      if (order_folders) {
        prepare_output_dir(order_out(oi));
        for (const std::string& name : job.rank() == 0 ? remove_stale_temporaries(order_out(oi)) : std::vector<std::string>{})
          std::printf("lvla_lifelong: removed %s/%s, a temporary file of an interrupted process\n", order_out(oi).c_str(), name.c_str());
      }
    }
    std::vector<RunResult> results(work.size());
    std::vector<FinalEval> final_evals(work.size());
    std::unique_ptr<PolicyLearner<float>> video_learner;
    std::string video_learner_method;
    std::vector<std::exception_ptr> errors(work.size());
    std::atomic<std::size_t> next{0};
    std::atomic<int> active{workers};
    auto worker = [&] {
      struct Leave {  // a worker out of runs hands its cores to the runs still in progress
        std::atomic<int>& active;
        bool share;
        int local;
        ~Leave() {
          const int left = --active;
          if (share && left > 0) set_num_threads(default_threads(left * local));
        }
      } leave{active, share_cores, local};
      for (std::size_t k; (k = next++) < work.size();) {
        try {
          std::unique_ptr<PolicyLearner<float>> l;
          results[k] = run_stream(work[k].method, *work[k].sd, ros[work[k].oi], work[k].keep_learner, l, &final_evals[k]);
          if (work[k].keep_learner) {
            video_learner = std::move(l);
            video_learner_method = work[k].method;
          }
        } catch (const std::exception& e) {
          // said at once: the other workers finish the runs they are in before it is rethrown
          std::fprintf(stderr, "lvla_lifelong: the %s run of seed %llu failed: %s (finishing the runs in progress)\n",
                       work[k].method.c_str(), static_cast<unsigned long long>(work[k].sd->seed), e.what());
          errors[k] = std::current_exception();
          next = work.size();  // stop handing out runs; the first error is rethrown below
        } catch (...) {
          errors[k] = std::current_exception();
          next = work.size();
        }
      }
    };
    {
      std::vector<std::thread> pool;
      for (int w = 1; w < workers; ++w) pool.emplace_back(worker);
      worker();
      for (std::thread& th : pool) th.join();
    }
    for (const std::exception_ptr& e : errors)
      if (e) std::rethrow_exception(e);
    if (job.size() > 1) {
      // every rank's runs are on disk (a sweep) or rank 0 has them (data-parallel): rank 0
      // writes the folder's tables from the run files once all ranks are done
      if (sweep) std::printf("lvla_lifelong: rank %d of %d: done with its runs\n", job.rank(), job.size());
      std::fflush(stdout);
      job.barrier();
      if (job.rank() != 0) return 0;
      if (sweep) {
        std::printf("lvla_lifelong: the sweep's runs by rank:\n");
        for (std::size_t r = 0; r < dealt.size(); ++r) {
          std::string names;
          for (const std::string& n : dealt[r]) names += (names.empty() ? "" : ", ") + n;
          std::printf("  rank %zu: %s\n", r, names.empty() ? "(none)" : names.c_str());
        }
      }
    }
    std::string tables;
    for (std::size_t oi = 0; oi < orders.size(); ++oi) {
      const std::string dir = order_out(oi);
      const RunOptions& ro = ros[oi];
      std::map<std::string, std::vector<RunResult>> finished;
      std::vector<FinalEval> order_evals;
      for (std::size_t k = 0; k < results.size(); ++k)
        if (work[k].oi == oi) {
          finished[results[k].method].push_back(std::move(results[k]));
          order_evals.push_back(final_evals[k]);
        }
      std::string order_tables;
      if (final_eval) {
        const std::string label = final_eval_label(want.temperature, P.replan, P.final_episodes);
        order_tables = render_final_eval(order_evals, label);
        write_text_atomic(dir + "/final_eval_" + label + ".md", order_tables);
      } else {
      add_folder_runs(dir, finished, ro, static_cast<Index>(seed_data.front()->order.size()));
      LVLA_CHECK(!finished.empty(), "no finished run in ", dir, " to tabulate");
      // results of every method and seed
      nlohmann::json all_runs = nlohmann::json::array();
      std::string csv = "method,seed,sr,for,acc,fwt,nbt,auc,trainable_parameters,replay_mib_per_task\n";
      nlohmann::json summary;
      for (const auto& kv : finished) {
        std::vector<MetricsReport> reps;
        for (const RunResult& r : kv.second) {
          all_runs.push_back(run_json(r));
          const MetricsReport m = run_metrics(r);
          reps.push_back(m);
          double mib = 0;
          for (double b : r.replay_bytes) mib += b / (1024.0 * 1024.0) / static_cast<double>(r.replay_bytes.size());
          csv += kv.first + "," + std::to_string(r.seed);
          for (double v : {m.sr, m.avg_forgetting, m.avg_acc, m.avg_fwt, m.avg_nbt, m.avg_auc}) {
            char b[32] = "";  // an empty cell where the metric is undefined (joint_offline's FOR, ...)
            if (!std::isnan(v)) std::snprintf(b, sizeof b, "%.4f", v);
            csv += std::string(",") + b;
          }
          char tail[64];
          std::snprintf(tail, sizeof tail, ",%lld,%.4f\n", static_cast<long long>(r.trainable), mib);
          csv += tail;
        }
        summary[kv.first] = metrics_to_json(aggregate_metrics(reps));
      }
      write_text_atomic(dir + "/runs.json", all_runs.dump(2));
      write_text_atomic(dir + "/summary.json", summary.dump(2));
      write_text_atomic(dir + "/results.csv", csv);
      const Index T = static_cast<Index>(finished.begin()->second.front().order.size());
      order_tables = render_tables(finished, T);
      write_text_atomic(dir + "/tables.md", order_tables);
      render_plots(finished, T, dir);
      }
      tables += (order_folders ? "# " + orders[oi] + " order (" + dir + ")\n\n" : std::string()) + order_tables;
    }

    if (!video_task.empty()) {
      LVLA_CHECK(video_learner != nullptr, "--video-method '", video_method, "' was not run");
      const std::string vdir = out + "/videos/" + video_learner_method + "_" + video_task;
      std::filesystem::create_directories(vdir);
      // a shorter episode than the last video's must not leave that one's later frames behind
      for (const auto& entry : std::filesystem::directory_iterator(vdir)) {
        const std::string name = entry.path().filename().string();
        if (name.rfind("frame_", 0) == 0 && entry.path().extension() == ".png") std::filesystem::remove(entry.path());
      }
      PolicyWorkspace<float> video_ws;
      const eval::BatchChunkFn act = eval::policy_chunks(video_learner->policy(), video_ws);
      int frame = 0;
      eval::EvalOptions vopt;
      vopt.replan = P.replan;
      vopt.sampler_seed = 123;
      vopt.hook = [&](const sim::Env& env, std::size_t, int) {
        const sim::CameraFrame f = env.render_agentview(256, 256);
        char name[64];
        std::snprintf(name, sizeof name, "/frame_%05d.png", frame++);
        sim::write_png(vdir + name, f.rgb.data(), 256, 256);
      };
      const double sr = evaluate_task(act, video_task, 1, 123, env_options(pc, P.layout, sim::DrawerApproach::Gap, P.scenes), vopt);
      const bool mp4 = sim::encode_video(vdir, vdir + ".mp4");
      std::printf("video: %d frames in %s%s (episode %s)\n", frame, vdir.c_str(), mp4 ? (" and " + vdir + ".mp4").c_str() : "",
                  sr > 0 ? "succeeded" : "failed");
    }
    std::printf("\n%s\n", tables.c_str());
    const std::string took = format_duration(std::chrono::duration<double>(std::chrono::steady_clock::now() - t_all).count());
    if (final_eval)
      std::printf("lvla_lifelong: final evaluation done in %s. Results in %s%s/final_eval_%s.md and <run>/final_eval/\n",
                  took.c_str(), out.c_str(), order_folders ? "/<order>" : "",
                  final_eval_label(want.temperature, P.replan, P.final_episodes).c_str());
    else
      std::printf("lvla_lifelong: done in %s. Results in %s%s/ (tables.md, results.csv, summary.json, runs.json, process.png)\n",
                  took.c_str(), out.c_str(), order_folders ? "/<order>" : "");
    return 0;
  } catch (const Error& e) {
    std::cerr << "\nlvla_lifelong: " << e.what() << "\n";
    return job.fail(2);
  } catch (const nlohmann::json::exception& e) {
    std::cerr << "\nlvla_lifelong: bad results file: " << e.what() << "\n";
    return job.fail(2);
  } catch (const std::exception& e) {  // not an lvla::Error: a defect of ours, or the system's (memory, files)
    std::cerr << "\nlvla_lifelong: unexpected failure: " << e.what() << "\n";
    return job.fail(3);
  }
}
