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

#include "pipeline.hpp"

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
  int completed = 0;
  std::string layout = "narrow";  // initial-state spread of the run's episodes
  std::string expert_approach = "fast";  // how the demonstrations' expert travels (older runs: fast)
  std::string drawer_approach = "gap";   // how it opens the drawer (sim::DrawerApproach; older runs: gap)
  std::string action_frame = "delta";    // the backbone's PolicyConfig::action_frame (older runs: delta)
  std::string state = "pose";            // the backbone's robot state (sim::StateLayout; older runs: pose)
  double lr_short = LearnerConfig{}.lr_short, lr_long = LearnerConfig{}.lr_long;  // dual LoRA rates
  double lr_gate = LearnerConfig{}.lr_gate;
  std::string gate_pool = "all";  // tokens of the gate context
  bool gate_context_norm = LearnerConfig{}.gate_context_norm;  // standardised gate context
  Index lora_rank = 0;        // adapter rank r of the run (0: not recorded, older runs)
  bool adapt_prefix = false;  // adapters on the prefix encoder too
  bool train_decoder = false; // joint / joint_offline: the whole decoder fine-tuned instead of adapters
  double temperature = 1.0;   // the action sampler's initial-noise scale at evaluation
  double ema_decay = 0;       // weight average within each task (LearnerConfig::ema_decay)
  double state_noise = 0;     // training states' noise (LearnerConfig::state_noise; older runs: none)
  double object_loss = 0;     // the auxiliary loss on the objects' positions (LearnerConfig::aux_weight)
  bool object_loss_decay = false;  // its weight decayed to 0 over each task (LearnerConfig::aux_decay)
  std::string object_loss_targets = "objects";  // what it regresses (AuxTargets; older runs: the objects)
  double lr_lora = LearnerConfig{}.lr_lora;  // single-LoRA / experts adapters' rate (older runs: the default)
  std::string joint_sampling = "tasks";  // Joint methods: LearnerConfig::joint_sampling (older runs: tasks)
  bool ema_warmup = false;    // LearnerConfig::ema_warmup
  bool lr_decay = false;      // cosine decay of the rate over each task's steps
  double lr_floor = LearnerConfig{}.lr_floor;  // its final factor
  int lr_decay_steps = 0;     // its length T: the steps of each task (0: no decay)
  int replan = 4;             // actions executed from each predicted chunk at evaluation
  int eval_episodes = 0;      // closed-loop episodes per task and evaluation (0: not recorded)
  int steps_per_stage = 0;    // training steps of each stage (joint_offline: its one stage; 0: not recorded)
  int demos = 0;              // demonstrations per task (0: not recorded, older runs)
  int batch = 0;              // current (and replay) samples per step (0: not recorded)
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
  j["layout"] = r.layout;
  j["expert_approach"] = r.expert_approach;
  j["drawer_approach"] = r.drawer_approach;
  j["action_frame"] = r.action_frame;
  j["state"] = r.state;
  j["lr_short"] = r.lr_short;
  j["lr_long"] = r.lr_long;
  j["lr_gate"] = r.lr_gate;
  j["gate_pool"] = r.gate_pool;
  j["gate_context"] = r.gate_context_norm ? "standardised" : "raw";
  j["lora_rank"] = r.lora_rank;
  j["adapt_prefix"] = r.adapt_prefix;
  j["train_decoder"] = r.train_decoder;
  j["temperature"] = r.temperature;
  j["ema_decay"] = r.ema_decay;
  j["state_noise"] = r.state_noise;
  j["object_loss"] = r.object_loss;
  j["object_loss_decay"] = r.object_loss_decay;
  j["object_loss_targets"] = r.object_loss_targets;
  j["lr_lora"] = r.lr_lora;
  j["joint_sampling"] = r.joint_sampling;
  j["ema_warmup"] = r.ema_warmup;
  j["lr_decay"] = r.lr_decay ? "cosine" : "none";
  j["lr_floor"] = r.lr_floor;
  j["lr_decay_steps"] = r.lr_decay_steps;
  j["replan"] = r.replan;
  j["eval_episodes"] = r.eval_episodes;
  j["steps_per_stage"] = r.steps_per_stage;
  j["demos"] = r.demos;
  j["batch"] = r.batch;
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
  r.completed = j.at("completed_tasks").get<int>();
  r.layout = j.value("layout", std::string("wide"));  // runs before the narrow spread existed were wide
  r.expert_approach = j.value("expert_approach", std::string("fast"));  // the only style before the option
  r.drawer_approach = j.value("drawer_approach", std::string("gap"));    // the only way before the option
  r.action_frame = j.value("action_frame", std::string("delta"));       // the only frame before the option
  r.state = j.value("state", std::string("pose"));                     // the only state before the option
  r.lr_short = j.value("lr_short", r.lr_short);
  r.lr_long = j.value("lr_long", r.lr_long);
  r.lr_gate = j.value("lr_gate", r.lr_gate);
  r.gate_pool = j.value("gate_pool", r.gate_pool);
  r.gate_context_norm = j.value("gate_context", std::string("raw")) == "standardised";  // older runs: raw
  r.lora_rank = j.value("lora_rank", Index(0));
  r.adapt_prefix = j.value("adapt_prefix", false);
  r.train_decoder = j.value("train_decoder", false);
  r.temperature = j.value("temperature", 1.0);  // older runs: the default
  r.ema_decay = j.value("ema_decay", 0.0);       // older runs: no average
  r.state_noise = j.value("state_noise", 0.0);   // older runs: none
  r.object_loss = j.value("object_loss", 0.0);   // older runs: none
  r.object_loss_decay = j.value("object_loss_decay", false);
  r.object_loss_targets = j.value("object_loss_targets", std::string("objects"));
  r.lr_lora = j.value("lr_lora", r.lr_lora);      // older runs: the default rate
  r.joint_sampling = j.value("joint_sampling", std::string("tasks"));  // older runs: the only way
  r.ema_warmup = j.value("ema_warmup", false);
  r.lr_decay = j.value("lr_decay", std::string("none")) == "cosine";  // older runs: constant rate
  r.lr_floor = j.value("lr_floor", r.lr_floor);
  r.lr_decay_steps = j.value("lr_decay_steps", 0);  // 0: not recorded (the first cosine runs)
  r.replan = j.value("replan", 4);                  // older runs: every preset's 4
  r.eval_episodes = j.value("eval_episodes", 0);
  r.steps_per_stage = j.value("steps_per_stage", 0);
  r.demos = j.value("demos", 0);
  r.batch = j.value("batch", 0);
  r.acc = AccuracyMatrix(tasks);
  const auto& a = j.at("accuracy");
  for (Index t = 0; t < tasks; ++t)
    for (Index i = 0; i < tasks; ++i)
      if (!a.at(static_cast<std::size_t>(t)).at(static_cast<std::size_t>(i)).is_null())
        r.acc.set(t, i, a[static_cast<std::size_t>(t)][static_cast<std::size_t>(i)].get<double>());
  r.train_seconds = j.at("train_seconds").get<std::vector<double>>();
  r.eval_seconds = j.at("eval_seconds").get<std::vector<double>>();
  r.replay_bytes = j.at("replay_bytes_per_task").get<std::vector<double>>();
  r.trainable = j.at("trainable_parameters").get<Index>();
  r.paraphrase_success = j.value("paraphrase_success", std::vector<double>{});
  r.gate_alpha = number_rows(j, "gate_alpha");
  r.gate_train_alpha = number_rows(j, "gate_train_alpha");
  return r;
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
  return md.str();
}

// The process figure: stability-plasticity scatter and ACC_t over tasks, via gnuplot when present.
void render_plots(const std::map<std::string, std::vector<RunResult>>& runs, Index tasks, const std::string& out) {
  const std::map<std::string, MethodMetrics> metrics = method_metrics(runs);
  std::ostringstream scatter;
  for (const auto& kv : runs) {
    const MetricsSummary& s = metrics.at(kv.first).summary;
    // plasticity: mean accuracy on a task right after learning it (FWT); stability: 1 - FOR
    const double plast = s.avg_fwt.mean;
    if (std::isnan(plast)) continue;  // joint_offline: evaluated once, at the end
    scatter << "\"" << kv.first << "\" " << 100 * (1 - (std::isnan(s.avg_forgetting.mean) ? 0 : s.avg_forgetting.mean)) << " "
            << 100 * plast << "\n";
  }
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
       << "set ylabel 'plasticity: accuracy right after learning (%)'\nset xrange [0:105]\nset yrange [0:105]\nset key off\n"
       << "plot '" << out << "/stability_plasticity.dat' using 2:3 with points pt 7 ps 2, '' using 2:3:1 with labels offset 1,1\n"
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
      const sim::EnvOptions eo = env_options(pc_, preset_.layout, preset_.expert_approach, preset_.drawer_approach);
      data_[k] = std::make_unique<TaskData<float>>(collect_task_data(order[k], preset_.demos_per_task,
                                                                     stream_demo_seed(seed, static_cast<std::uint64_t>(t)),
                                                                     pc_.horizon, eo, t, true, nullptr, 0.0,
                                                                     pc_.action_frame, aux_));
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
  double lr_short = 0, lr_long = 0, lr_gate = 0;  // dual-LoRA rates; 0 keeps LearnerConfig's defaults
  GatePool gate_pool = GatePool::All;
  bool gate_context_norm = true;
  double temperature = 1.0;
  double ema_decay = 0;
  bool ema_warmup = false;
  bool lr_decay = false;  // cosine decay of the rate over each task's steps, to lr_floor
  double lr_floor = LearnerConfig{}.lr_floor;
  // evaluate finished runs' final policies again (temperature, replan and episodes of this call)
  // instead of training; written to <run>/final_eval/<final_eval_label>.json
  bool final_eval = false;
  bool train_decoder = false;  // joint / joint_offline: fine-tune the decoder instead of adapters
  double state_noise = 0;      // LearnerConfig::state_noise
  double object_loss = 0;      // LearnerConfig::aux_weight on the objects' positions
  JointSampling joint_sampling = JointSampling::Tasks;  // Joint methods only (LearnerConfig::joint_sampling)
  bool object_loss_decay = false;  // LearnerConfig::aux_decay
  double lr_lora = 0;              // LearnerConfig::lr_lora; 0 keeps its default
  AuxTargets object_loss_targets = AuxTargets::Objects;  // what the object loss regresses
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
  StreamSetup st;
  LearnerConfig& lc = st.lc;
  lc.batch_current = P.batch;
  lc.batch_replay = P.batch;
  if (o.lr_short > 0) lc.lr_short = o.lr_short;
  if (o.lr_long > 0) lc.lr_long = o.lr_long;
  if (o.lr_gate > 0) lc.lr_gate = o.lr_gate;
  lc.gate_context_norm = o.gate_context_norm;
  lc.ema_decay = o.ema_decay;
  lc.ema_warmup = o.ema_warmup;
  lc.state_noise = o.state_noise;
  lc.aux_weight = o.object_loss;
  lc.aux_decay = o.object_loss_decay;
  if (o.lr_lora > 0) lc.lr_lora = o.lr_lora;
  MethodSpec& spec = st.spec;
  spec = method_spec(method);
  lc.joint_sampling = spec.joint ? o.joint_sampling : JointSampling::Tasks;  // the others train on one task
  if (o.train_decoder) {
    spec.adapter = AdapterKind::None;
    spec.train_decoder = true;
  }
  // joint_offline trains one stage on every task's data and is evaluated once, after it
  const int steps_task = spec.offline ? (P.joint_offline_steps > 0 ? P.joint_offline_steps
                                                                   : P.steps_per_task * P.joint_offline_factor * static_cast<int>(T))
                         : spec.joint ? P.steps_per_task * P.joint_steps_factor : P.steps_per_task;
  st.steps_task = steps_task;
  lc.lr_floor = o.lr_floor;
  LVLA_CHECK(!o.lr_decay || steps_task > lc.warmup_steps, "--lr-decay cosine: ", method, " trains ", steps_task,
             " steps per task, no more than the ", lc.warmup_steps, " warm-up steps, so there is nothing to decay; "
             "pass more --steps or leave --lr-decay out");
  if (o.lr_decay) lc.lr_decay_steps = steps_task;
  PolicyConfig& mpc = st.mpc;
  mpc = o.pc;  // atomic_vla opens one LoRA expert per task: one for every task of the stream
  if (spec.adapter == AdapterKind::Experts) mpc.adapter.max_experts = std::max(mpc.adapter.max_experts, T);
  mpc.gate_pool = o.gate_pool;
  RunResult& r = st.record;
  r.method = method;
  r.layout = sim::layout_spread_name(P.layout);
  r.expert_approach = sim::expert_approach_name(P.expert_approach);
  r.drawer_approach = sim::drawer_approach_name(P.drawer_approach);
  r.action_frame = action_frame_name(mpc.action_frame);
  r.state = sim::state_layout_name(sim::state_layout_for_dim(static_cast<long>(mpc.state_dim)));
  r.lr_short = lc.lr_short;
  r.lr_long = lc.lr_long;
  r.lr_gate = lc.lr_gate;
  r.gate_pool = gate_pool_name(o.gate_pool);
  r.gate_context_norm = lc.gate_context_norm;
  r.lora_rank = mpc.adapter.lora.rank;
  r.adapt_prefix = mpc.adapt_prefix;
  r.train_decoder = spec.train_decoder;
  r.temperature = o.temperature;
  r.ema_decay = lc.ema_decay;
  r.state_noise = lc.state_noise;
  r.object_loss = lc.aux_weight;
  r.object_loss_decay = lc.aux_decay;
  r.object_loss_targets = aux_targets_name(o.object_loss_targets);
  r.lr_lora = lc.lr_lora;
  r.joint_sampling = joint_sampling_name(lc.joint_sampling);
  r.ema_warmup = lc.ema_warmup;
  r.lr_decay = o.lr_decay;
  r.lr_floor = lc.lr_floor;
  r.lr_decay_steps = lc.lr_decay_steps;
  r.replan = P.replan;
  r.eval_episodes = P.eval_episodes;
  r.steps_per_stage = steps_task;
  r.demos = P.demos_per_task;
  r.batch = P.batch;
  r.acc = AccuracyMatrix(T);
  return st;
}

// The first setting in which a run differs from what this call would run for its method (empty:
// none; a setting an older run did not record counts as the same). `sampler` false leaves out
// the evaluation's settings (--temperature, --replan, --eval-episodes), which --final-eval may
// change. The one list of settings behind both --resume's refusals and the folder's tables.
std::string settings_difference(const RunResult& r, const RunResult& want, bool sampler = true) {
  std::ostringstream d;
  d << std::boolalpha;
  auto differs = [&](bool same, const char* name, const auto& have, const auto& would) {
    if (same || d.tellp() > 0) return;
    d << name << " " << have << " (this call: " << would << ")";
  };
  differs(r.layout == want.layout, "--layout", r.layout, want.layout);
  differs(r.expert_approach == want.expert_approach, "--expert-approach", r.expert_approach, want.expert_approach);
  differs(r.drawer_approach == want.drawer_approach, "--drawer-approach", r.drawer_approach, want.drawer_approach);
  differs(r.action_frame == want.action_frame, "the backbone's action frame", r.action_frame, want.action_frame);
  differs(r.state == want.state, "the backbone's robot state", r.state, want.state);
  differs(r.demos == 0 || r.demos == want.demos, "--demos", r.demos, want.demos);
  differs(r.batch == 0 || r.batch == want.batch, "batch", r.batch, want.batch);
  differs(r.steps_per_stage == 0 || r.steps_per_stage == want.steps_per_stage, "steps per stage", r.steps_per_stage,
          want.steps_per_stage);
  differs(r.lora_rank == 0 || r.lora_rank == want.lora_rank, "--lora-rank", r.lora_rank, want.lora_rank);
  differs(r.adapt_prefix == want.adapt_prefix, "--adapt-prefix", r.adapt_prefix, want.adapt_prefix);
  differs(r.train_decoder == want.train_decoder, "--train-decoder", r.train_decoder, want.train_decoder);
  differs(r.ema_decay == want.ema_decay, "--ema", r.ema_decay, want.ema_decay);
  differs(r.state_noise == want.state_noise, "--state-noise", r.state_noise, want.state_noise);
  differs(r.object_loss == want.object_loss, "--object-loss", r.object_loss, want.object_loss);
  differs(r.object_loss_decay == want.object_loss_decay, "--object-loss-decay", r.object_loss_decay,
          want.object_loss_decay);
  differs(r.object_loss_targets == want.object_loss_targets, "--object-loss-targets", r.object_loss_targets,
          want.object_loss_targets);
  differs(r.lr_lora == want.lr_lora, "--lr-lora", r.lr_lora, want.lr_lora);
  differs(r.joint_sampling == want.joint_sampling, "--joint-sampling", r.joint_sampling, want.joint_sampling);
  differs(r.ema_warmup == want.ema_warmup, "--ema-warmup", r.ema_warmup, want.ema_warmup);
  auto decay = [](const RunResult& x) { return x.lr_decay ? detail::cat("cosine --lr-floor ", x.lr_floor) : std::string("none"); };
  differs(r.lr_decay == want.lr_decay && (!r.lr_decay || r.lr_floor == want.lr_floor), "--lr-decay", decay(r), decay(want));
  differs(!want.lr_decay || r.lr_decay_steps == 0 || r.lr_decay_steps == want.lr_decay_steps,
          "a rate decay over steps per task", r.lr_decay_steps, want.lr_decay_steps);
  if (sampler) {
    differs(r.temperature == want.temperature, "--temperature", r.temperature, want.temperature);
    differs(r.replan == want.replan, "--replan", r.replan, want.replan);
    differs(r.eval_episodes == 0 || r.eval_episodes == want.eval_episodes, "--eval-episodes", r.eval_episodes,
            want.eval_episodes);
  }
  if (method_spec(r.method).adapter == AdapterKind::DualLora) {  // settings only dual-LoRA runs use
    differs(r.lr_short == want.lr_short && r.lr_long == want.lr_long && r.lr_gate == want.lr_gate,
            "--lr-short / --lr-long / --lr-gate", r.lr_short, want.lr_short);
    differs(r.gate_pool == want.gate_pool, "--gate-pool", r.gate_pool, want.gate_pool);
    differs(r.gate_context_norm == want.gate_context_norm, "--raw-gate-context", !r.gate_context_norm,
            !want.gate_context_norm);
  }
  return d.str();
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
    std::printf("lvla_lifelong: the tables also cover %zu earlier run(s) in %s with these settings: %s\n", added.size(),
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
  RunResult r = setup.record;
  r.seed = seed;
  r.order = order;
  LVLA_CHECK(!o.final_eval || std::filesystem::exists(run_file), "--final-eval: ", run_file,
             " not found: run the stream first (the same command without --final-eval), or pass its --out");
  if (o.resume && std::filesystem::exists(run_file)) {
    std::ifstream f(run_file);
    nlohmann::json j;
    f >> j;
    r = run_from_json(j, T);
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
    if (r.completed > 0 && (!finished || want_final || o.final_eval || (o.paraphrases && r.paraphrase_success.empty()))) {
      learner->load_state(run_dir + "/state");
      if (finished && learner->tasks_done() != stages) {  // older runs kept no state after the last task
        std::printf("%s note: no state after the last task; evaluating final_policy.safetensors with a fresh sampler\n",
                    tag.c_str());
        learner->policy().load(run_dir + "/final_policy.safetensors");
      }
    }
    if (!o.final_eval) {
      // a Joint learner trains on the finished tasks' data again; a finished stream trains no
      // more (its tables, paraphrases or video need the policy only), so no data is collected
      if (!finished)
        for (int t = 0; t < r.completed; ++t) learner->restore_seen_task(sd.task(t));
      std::printf("%s resuming after task %d/%lld\n", tag.c_str(), r.completed, static_cast<long long>(T));
    }
  }
  const int every = o.parallel ? std::clamp(steps_task / 4, 50, 2000) : 50;
  PolicyLearner<float>& L = *learner;
  L.policy().set_sampling_temperature(o.temperature);  // an inference setting: checkpoints do not hold it
  ChunkPolicy act = [&](const std::uint8_t* img, const std::string& text, const Vec<float>& st) {
    return L.predict(img, text, st);
  };
  // success on task i of the order: the same seeded episodes at every evaluation of the stream
  auto evaluate_seen = [&](Index i) {
    return evaluate_task(act, order[static_cast<std::size_t>(i)], P.eval_episodes,
                         500000 + 1000 * static_cast<std::uint64_t>(i), P.replan, pc.action_frame,
                         env_options(pc, P.layout));
  };
  if (o.final_eval) {
    // The same episodes (seeds) as the stream's evaluations, so the two rows are paired. The
    // sampler continues from the state saved after the last task: the same call gives the same
    // numbers, and at temperature 0 (no sampler noise) the stream's own settings reproduce its
    // last row exactly.
    LVLA_CHECK(final_eval != nullptr, "run_stream: --final-eval needs somewhere to put its results");
    FinalEval& fe = *final_eval;
    fe.method = method;
    fe.seed = seed;
    const auto t0 = std::chrono::steady_clock::now();
    for (Index i = 0; i < T; ++i) {
      fe.success.push_back(evaluate_seen(i));
      fe.stream_success.push_back(r.acc.at(T - 1, i));
      std::printf("%s%s final evaluation: task %lld/%lld %-42s %s%%", o.parallel ? "" : "\r", tag.c_str(),
                  static_cast<long long>(i + 1), static_cast<long long>(T), order[static_cast<std::size_t>(i)].c_str(),
                  pct(fe.success.back()).c_str());
      std::printf(o.parallel ? "\n" : "   ");
      std::fflush(stdout);
    }
    fe.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (!o.parallel) std::printf("\n");
    const std::string label = final_eval_label(o.temperature, P.replan, P.eval_episodes);
    nlohmann::json j;
    j["method"] = method;
    j["seed"] = seed;
    j["order"] = order;
    j["temperature"] = o.temperature;
    j["replan"] = P.replan;
    j["episodes"] = P.eval_episodes;
    j["success"] = fe.success;
    j["sr"] = std::accumulate(fe.success.begin(), fe.success.end(), 0.0) / static_cast<double>(T);
    j["stream"] = {{"temperature", r.temperature}, {"replan", r.replan}, {"final_success", fe.stream_success},
                   {"sr", run_metrics(r).sr}};
    j["eval_seconds"] = fe.seconds;
    std::filesystem::create_directories(run_dir + "/final_eval");
    const std::string file = run_dir + "/final_eval/" + label + ".json";
    write_text_atomic(file, j.dump(2));
    std::string line = tag + " final evaluation (" + label + "):";
    for (double v : fe.success) line += " " + pct(v);
    line += "  SR " + pct(j["sr"].get<double>()) + "%, the stream's " + pct(j["stream"]["sr"].get<double>()) + "% (" + file + ")\n";
    std::fputs(line.c_str(), stdout);
    if (o.temperature == 0 && r.temperature == 0 && P.replan == r.replan) {
      // deterministic sampling at the stream's settings: a check of the checkpoint and the simulator
      // (older runs did not record their episodes: only a match says anything there)
      if (fe.success == fe.stream_success) std::printf("%s at the stream's own settings: reproduces its last evaluation\n", tag.c_str());
      else if (P.eval_episodes == r.eval_episodes) std::printf("%s note: at the stream's own deterministic settings the success differs from its last evaluation "
                       "(the simulator or the checkpoint changed)\n", tag.c_str());
    }
    std::fflush(stdout);
    return r;
  }
  // joint_offline's one stage stands in the place of the stream's last: it fills the final row
  for (Index t = spec.offline && r.completed < T ? T - 1 : r.completed; t < T; ++t) {
    const TaskData<float>& d = sd.task(spec.offline ? 0 : t);
    if (spec.offline)
      for (Index i = 1; i < T; ++i) sd.task(i);  // (collected before the training clock starts)
    const auto t0 = std::chrono::steady_clock::now();
    L.begin_task(d);
    if (spec.offline)
      for (Index i = 1; i < T; ++i) L.restore_seen_task(sd.task(i));
    const std::string stage_name = spec.offline ? "all " + std::to_string(T) + " tasks"
                                                : "task " + std::to_string(t + 1) + "/" + std::to_string(T) + " " +
                                                      order[static_cast<std::size_t>(t)];
    double avg = 0, aux_avg = 0;  // the auxiliary loss's own average (--object-loss)
    // the gate's mean alpha on current / replay rows: over the task, and over the progress window
    double a_sum[2] = {0, 0}, a_win[2] = {0, 0};
    long a_n[2] = {0, 0}, a_wn[2] = {0, 0};
    for (int s = 1; s <= steps_task; ++s) {
      const StepLosses losses = L.train_step();
      avg = s == 1 ? losses.total : 0.95 * avg + 0.05 * losses.total;
      aux_avg = s == 1 ? losses.aux : 0.95 * aux_avg + 0.05 * losses.aux;
      for (const auto& ar : L.last_step_alphas()) {
        const int k = ar.second ? 1 : 0;
        a_sum[k] += ar.first;
        a_win[k] += ar.first;
        ++a_n[k];
        ++a_wn[k];
      }
      if (s % every == 0 || s == steps_task) {
        const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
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
          std::snprintf(b, sizeof b, "  %s %.3f", aux_targets_name(o.object_loss_targets), aux_avg);  // e.g. "objects"
          gate += b;
        }
        std::printf("%s%s %-53s step %4d/%d loss %.4f%s  ETA %s %s%s", o.parallel ? "" : "\r", tag.c_str(),
                    stage_name.c_str(), s, steps_task, avg, gate.c_str(), spec.offline ? "training" : "task",
                    format_duration(el / s * (steps_task - s)).c_str(), o.parallel ? "\n" : "   ");
        std::fflush(stdout);
      }
    }
    L.end_task();
    const auto by_task = L.gate_alpha_by_task();
    if (!by_task.empty()) {
      std::vector<double> row;
      std::string gl = tag + " gate alpha per task:";
      for (Index i = 0; i <= t; ++i) {
        const auto it = by_task.find(static_cast<std::int64_t>(i));
        row.push_back(it == by_task.end() ? std::nan("") : it->second);
        char b[16];
        std::snprintf(b, sizeof b, " %.3f", row.back());
        gl += b;
      }
      r.gate_alpha.push_back(row);
      r.gate_train_alpha.push_back({a_n[0] ? a_sum[0] / a_n[0] : std::nan(""), a_n[1] ? a_sum[1] / a_n[1] : std::nan("")});
      if (!o.parallel) std::printf("\n");
      std::fputs((gl + "\n").c_str(), stdout);
    }
    const double train_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const auto t1 = std::chrono::steady_clock::now();
    if (!o.parallel) std::printf("\n");
    for (Index i = 0; i <= t; ++i) {
      r.acc.set(t, i, evaluate_seen(i));
    }
    const double eval_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
    std::string line = tag + (spec.offline ? std::string(" after training on all tasks") : " after task " + std::to_string(t + 1)) + ": success";
    for (Index i = 0; i <= t; ++i) line += " " + pct(r.acc.at(t, i));
    line += "  (train " + format_duration(train_s) + ", eval " + format_duration(eval_s) + ")\n";
    std::fputs(line.c_str(), stdout);
    std::fflush(stdout);
    r.train_seconds.push_back(train_s);
    r.eval_seconds.push_back(eval_s);
    const auto bytes = L.replay_bytes_by_task();
    const auto it = bytes.find(t);
    r.replay_bytes.push_back(it == bytes.end() ? 0.0 : static_cast<double>(it->second));
    r.trainable = L.trainable_parameters();
    r.completed = static_cast<int>(t + 1);
    L.save_state(run_dir + "/state");
    if (t + 1 == T) L.policy().save(run_dir + "/final_policy.safetensors");  // before run.json says 'finished'
    write_text_atomic(run_file, run_json(r).dump(2));
  }
  if (o.paraphrases && r.paraphrase_success.empty()) {
    for (Index i = 0; i < T; ++i) {
      const sim::Task& task = sim::find_task(order[static_cast<std::size_t>(i)]);
      double sr = 0;
      const int variants = static_cast<int>(task.paraphrases.size());
      for (int v = 1; v <= variants; ++v) {
        sim::EnvOptions eo = env_options(pc, P.layout);
        eo.instruction_variant = v;
        sr += evaluate_task(act, task.name, P.eval_episodes, 700000 + 1000 * static_cast<std::uint64_t>(i), P.replan,
                            pc.action_frame, eo) / variants;
      }
      r.paraphrase_success.push_back(sr);
    }
    write_text_atomic(run_file, run_json(r).dump(2));
  }
  const MetricsReport m = run_metrics(r);
  std::printf("%s SR %.1f%%  FOR %s%%  (%s)\n", tag.c_str(), 100 * m.sr, pct(m.avg_forgetting).c_str(), run_file.c_str());
  std::fflush(stdout);
  return r;
}

}  // namespace

int main(int argc, char** argv) {
  std::string methods_arg = "lifelong_vla,er,sft";
  std::string preset_name = "small";
  std::string backbone = "data/backbone.safetensors";
  std::string out = "results/small";
  std::vector<std::uint64_t> seeds{0};
  std::string order_arg = "canonical";
  std::string layout_arg = "narrow", approach_arg = "fast", drawer_arg = "gap";
  double lr_short = 0, lr_long = 0, lr_gate = 0;
  std::string gate_pool_arg = "all";
  int demos = 0, steps = 0, offline_steps = 0, eval_episodes = 0, tasks_limit = 0, jobs = 1, replan = 0;
  bool final_eval = false;
  bool resume = false, paraphrases = false, raw_gate_context = false, adapt_prefix = false, ema_warmup = false;
  bool train_decoder = false;
  double temperature = 1.0, ema_decay = 0, lr_floor = LearnerConfig{}.lr_floor, state_noise = 0;
  double object_loss = 0, lr_lora = 0;
  bool object_loss_decay = false;
  std::string object_loss_targets_arg = "objects";
  std::string lr_decay_arg = "none", joint_sampling_arg = "tasks";
  int lora_rank = 0;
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
  app.add_option("--seeds", seeds, "seeds (several give mean and standard deviation)");
  app.add_option("--order", order_arg, "task order: canonical, reverse, or shuffle (per seed)");
  app.add_option("--layout", layout_arg, "initial-state spread: narrow (LIBERO-like, each object within 2.5 cm of the "
                 "task's nominal layout) or wide (anywhere in the task's regions)")->multi_option_policy(last);
  app.add_option("--expert-approach", approach_arg, expert_approach_help())
      ->check(CLI::IsMember({"fast", "smooth"}))->multi_option_policy(last);
  app.add_option("--drawer-approach", drawer_arg, drawer_approach_help())
      ->check(CLI::IsMember({"gap", "contact"}))->multi_option_policy(last);
  app.add_option("--lr-short", lr_short, "dual LoRA: short-term pathway rate eta_sh (default 1e-3)")->check(CLI::PositiveNumber);
  app.add_option("--lr-long", lr_long, "dual LoRA: long-term pathway rate eta_lg, < eta_sh (default 3e-4)")->check(CLI::PositiveNumber);
  app.add_option("--lr-gate", lr_gate, "dual LoRA: rate of the shared gate (default 1e-2)")->check(CLI::PositiveNumber);
  app.add_option("--gate-pool", gate_pool_arg, "dual LoRA: prefix tokens averaged into the gate context, all "
                 "(default) or text (the instruction's only)")->multi_option_policy(last);
  app.add_flag("--raw-gate-context", raw_gate_context, "dual LoRA: feed the gate raw pooled features instead of "
               "standardising them with the first task's statistics (how runs before the standardisation behaved)");
  app.add_option("--lora-rank", lora_rank, "adapter rank r of every LoRA pathway (default 16; the scale alpha / r "
                 "is kept)")->check(CLI::PositiveNumber);
  app.add_option("--temperature", temperature, "scale of the action sampler's initial noise at evaluation (1, the "
                 "default: the learned distribution; 0: every chunk from the prior's mean, deterministic)")
      ->check(CLI::Range(0.0, 10.0));
  app.add_option("--state-noise", state_noise, state_noise_help())->check(CLI::Range(0.0, 10.0));
  app.add_option("--object-loss", object_loss, "weight of an auxiliary loss (0, the default: off; e.g. 0.1): a linear "
                 "head on the decoder's pooled action features regresses the five objects' (x, y) table positions at "
                 "each training sample's step, standardised per task, so the trained weights must carry where the "
                 "objects are from the image (LearnerConfig::aux_weight)")->check(CLI::Range(0.0, 100.0));
  app.add_flag("--object-loss-decay", object_loss_decay, "decay --object-loss's weight with a cosine to 0 over each "
               "task's steps, so it shapes the early fit and the end is left to the action loss (needs "
               "--lr-decay cosine, whose length it shares; LearnerConfig::aux_decay)");
  app.add_option("--object-loss-targets", object_loss_targets_arg, "what --object-loss regresses: objects (the "
                 "default: the five objects' (x, y)), objects_tcp (those, then the TCP's (x, y, z)) or tcp (the TCP's "
                 "position alone); with --state gripper backbones the TCP targets make the trained weights carry where "
                 "the arm is from the image, as the state does not")
      ->check(CLI::IsMember({"objects", "objects_tcp", "tcp"}));
  app.add_option("--lr-lora", lr_lora, "learning rate of the single-LoRA and expert adapters (joint, joint_offline, "
                 "er, lwf_lora, ewc, info_vla, atomic_vla, lifelong_vla_single_lora, and the --object-loss head; default 1e-3; the dual pathways' are "
                 "--lr-short / --lr-long)")->check(CLI::PositiveNumber);
  app.add_option("--joint-sampling", joint_sampling_arg, "joint and joint_offline: how each training sample is drawn "
                 "from the tasks' demonstrations: tasks (the default: a uniformly chosen task, then one of its samples, "
                 "so every task weighs the same) or samples (uniformly from the union of every task's samples, one "
                 "dataset as in the paper's Joint, so each task weighs as its number of steps; "
                 "LearnerConfig::joint_sampling)")
      ->check(CLI::IsMember({"tasks", "samples"}))->multi_option_policy(last);
  app.add_option("--ema", ema_decay, "average the trained weights within each task with this decay (0, the "
                 "default: off; 0.99 averages over about 100 steps); the average is what is evaluated, "
                 "distilled from and trained on from the next task")
      ->check(CLI::Range(0.0, 0.999999));
  app.add_flag("--ema-warmup", ema_warmup, "warm the average's decay up over each task, min(D, (1 + n) / (10 + n)) "
               "at step n, so the task's starting weights are forgotten within tens of steps");
  app.add_option("--lr-decay", lr_decay_arg, "learning-rate schedule within each task after the warm-up: none (the "
                 "default: constant) or cosine (to --lr-floor times the rate at the task's last step)")
      ->check(CLI::IsMember({"none", "cosine"}))->multi_option_policy(last);
  CLI::Option* lr_floor_opt = app.add_option("--lr-floor", lr_floor, "final factor of --lr-decay cosine (default 0.1)")->check(CLI::Range(0.0, 1.0));
  app.add_flag("--adapt-prefix", adapt_prefix, "put the adapters on the prefix encoder too (slower: the prefix is "
               "then re-encoded at every step)");
  app.add_flag("--train-decoder", train_decoder, "joint and joint_offline only: fine-tune the whole action expert "
               "(decoder, state / action projections, action-time MLP; at the backbone rate 1e-4) instead of LoRA "
               "adapters on it, the prefix encoder frozen as before (a check of the adapters' capacity)");
  app.add_option("--demos", demos, "override: demonstrations per task")->check(CLI::NonNegativeNumber);
  app.add_option("--steps", steps, "override: training steps per task")->check(CLI::NonNegativeNumber);
  app.add_option("--offline-steps", offline_steps, "override: joint_offline's training steps (default: 2 x tasks x the "
                 "steps per task; the paper preset's 40,000 are the paper's Joint steps)")->check(CLI::NonNegativeNumber);
  app.add_option("--eval-episodes", eval_episodes, "override: closed-loop episodes per task")->check(CLI::NonNegativeNumber);
  app.add_option("--tasks", tasks_limit, "use only the first N tasks of the order (0: all 10)")->check(CLI::NonNegativeNumber);
  app.add_option("--jobs", jobs, "runs (method x seed) trained at once, one thread each; results do not depend on it")
      ->check(CLI::PositiveNumber)->multi_option_policy(last);
  app.add_option("--replan", replan, "override: actions executed from each predicted chunk before the policy is "
                 "queried again at evaluation (1 to the chunk length; the presets' 4)")->check(CLI::PositiveNumber);
  app.add_flag("--resume", resume, "continue interrupted runs from their last completed task");
  app.add_flag("--final-eval", final_eval, "no training: evaluate the final policy of the finished runs in --out again "
               "with this call's --temperature, --replan and --eval-episodes (the stream's episodes), writing "
               "<run>/final_eval/<settings>.json and final_eval_<settings>.md; the other options must match the runs'");
  app.add_flag("--paraphrases", paraphrases, "also evaluate the final policy with paraphrased instructions");
  app.add_option("--video-task", video_task, "save a rollout video (PNG frames, mp4 with ffmpeg) of this task after the stream")->multi_option_policy(last);
  app.add_option("--video-method", video_method, "method whose final policy the video shows (default: the first)");
  CLI11_PARSE(app, argc, argv);

  try {
    Preset P = preset(preset_name);
    if (demos) P.demos_per_task = demos;
    if (steps) P.steps_per_task = steps;
    if (offline_steps) P.joint_offline_steps = offline_steps;
    if (eval_episodes) P.eval_episodes = eval_episodes;
    if (replan) P.replan = replan;
    P.layout = sim::layout_spread_from_name(layout_arg);
    P.expert_approach = sim::expert_approach_from_name(approach_arg);
    P.drawer_approach = sim::drawer_approach_from_name(drawer_arg);
    std::vector<std::string> methods;
    if (methods_arg == "all") methods = method_names();
    else {
      std::stringstream ss(methods_arg);
      for (std::string m; std::getline(ss, m, ',');)
        if (!m.empty()) methods.push_back((method_spec(m), m));  // validates the name
    }
    LVLA_CHECK(!methods.empty(), "--methods: no method given");
    LVLA_CHECK(offline_steps == 0 || std::find(methods.begin(), methods.end(), "joint_offline") != methods.end(),
               "--offline-steps sets joint_offline's training: add joint_offline to --methods, or leave it out");
    LVLA_CHECK(lr_floor_opt->count() == 0 || lr_decay_arg == "cosine", "--lr-floor sets the end of the cosine decay: "
               "pass --lr-decay cosine too");
    LVLA_CHECK(!object_loss_decay || object_loss > 0, "--object-loss-decay decays the object loss's weight: pass "
               "--object-loss W (e.g. 0.1) too");
    LVLA_CHECK(object_loss_targets_arg == "objects" || object_loss > 0, "--object-loss-targets sets what the object "
               "loss regresses: pass --object-loss W (e.g. 0.1) too");
    LVLA_CHECK(!object_loss_decay || lr_decay_arg == "cosine", "--object-loss-decay decays over the rate decay's "
               "steps: pass --lr-decay cosine too");
    LVLA_CHECK(!final_eval || !paraphrases, "--final-eval evaluates the canonical instructions: leave --paraphrases out");
    if (final_eval) resume = true;  // it reads the finished runs
    for (const std::string& m : methods)
      LVLA_CHECK(!train_decoder || m == "joint" || m == "joint_offline", "--train-decoder replaces Joint's adapters by "
                 "the whole decoder; ", m, " has no such variant: run it without --train-decoder");
    LVLA_CHECK(joint_sampling_arg == "tasks" || std::any_of(methods.begin(), methods.end(), [](const std::string& m) {
                 return method_spec(m).joint;
               }), "--joint-sampling samples sets how Joint methods draw from every task's data; --methods ", methods_arg,
               " has none: add joint or joint_offline, or leave it out");
    LVLA_CHECK(!train_decoder || lora_rank == 0, "--train-decoder trains no adapters: leave --lora-rank out");
    // --lr-lora is the single-LoRA / expert adapters' rate and the object-loss head's; with only
    // dual-LoRA, SFT or whole-decoder runs and no object loss it would change nothing
    LVLA_CHECK(lr_lora == 0 || object_loss > 0 || (!train_decoder && std::any_of(methods.begin(), methods.end(),
                   [](const std::string& m) {
                     const AdapterKind k = method_spec(m).adapter;
                     return k == AdapterKind::Lora || k == AdapterKind::Experts;
                   })),
               "--lr-lora sets the single-LoRA and expert adapters' rate (and the --object-loss head's); --methods ",
               methods_arg, train_decoder ? " with --train-decoder" : "", " trains none: the dual pathways' rates are "
               "--lr-short / --lr-long, SFT's and the decoder's the backbone rate; leave --lr-lora out");
    LVLA_CHECK(!ema_warmup || ema_decay > 0, "--ema-warmup warms up the weight average: pass --ema D (e.g. 0.99) too");
    LVLA_CHECK(order_arg == "canonical" || order_arg == "reverse" || order_arg == "shuffle",
               "--order must be canonical, reverse or shuffle, got '", order_arg, "'");
    LVLA_CHECK(std::filesystem::exists(backbone), "backbone checkpoint '", backbone,
               "' not found: run lvla_pretrain first (or pass --backbone)");
    const auto header = VlaPolicy<float>::read_checkpoint_header(backbone);
    PolicyConfig pc = header.first;
    if (lora_rank > 0) {
      pc.adapter.lora.alpha *= static_cast<double>(lora_rank) / static_cast<double>(pc.adapter.lora.rank);
      pc.adapter.lora.rank = lora_rank;
    }
    if (adapt_prefix) pc.adapt_prefix = true;
    LVLA_CHECK(P.replan <= pc.horizon, "--replan ", P.replan, ": the policy predicts chunks of ", pc.horizon,
               " actions, so at most ", pc.horizon, " can be executed before it is queried again");
    const WordTokenizer& vocab = header.second;
    LVLA_CHECK(!final_eval || std::filesystem::is_directory(out), "--final-eval: results directory '", out,
               "' not found: run the stream first, or pass its --out");
    std::filesystem::create_directories(out);
    std::printf("lvla_lifelong: preset %s (%d demos/task, %d steps/task, %d eval episodes/task, %s layouts, %s expert "
                "approach, %s drawer approach, %s actions, %s state), methods %s, %zu seed(s)\n",
                P.name.c_str(), P.demos_per_task, P.steps_per_task, P.eval_episodes, sim::layout_spread_name(P.layout),
                sim::expert_approach_name(P.expert_approach), sim::drawer_approach_name(P.drawer_approach),
                action_frame_name(pc.action_frame),
                sim::state_layout_name(sim::state_layout_for_dim(static_cast<long>(pc.state_dim))),
                methods_arg.c_str(), seeds.size());

    if (joint_sampling_arg == "samples")
      std::printf("lvla_lifelong: Joint methods draw each training sample from the union of the tasks' samples\n");
    // Every (seed, method) run is independent (own learner, own seeded RNGs, seeded episodes), so
    // runs go to `jobs` worker threads and the results do not depend on how many there are.
    const auto t_all = std::chrono::steady_clock::now();
    std::vector<std::unique_ptr<SeedData>> seed_data;
    for (std::uint64_t seed : seeds) {
      std::vector<std::string> order = sim::task_names(sim::TaskSuite::Lifelong);
      if (order_arg == "reverse") std::reverse(order.begin(), order.end());
      if (order_arg == "shuffle") {
        Rng orng(seed * 7919 + 1);
        orng.shuffle(order);
      }
      if (tasks_limit > 0 && tasks_limit < static_cast<int>(order.size())) order.resize(static_cast<std::size_t>(tasks_limit));
      seed_data.push_back(std::make_unique<SeedData>(seed, order, P, pc, aux_targets_from_name(object_loss_targets_arg)));
    }
    struct Job {
      SeedData* sd;
      std::string method;
      bool keep_learner;
    };
    std::vector<Job> work;
    for (std::size_t k = 0; k < seed_data.size(); ++k)
      for (const std::string& m : methods)
        work.push_back({seed_data[k].get(), m,
                        !video_task.empty() && k + 1 == seed_data.size() &&
                            (video_method.empty() ? m == methods.front() : m == video_method)});
    const int workers = std::max(1, std::min<int>(jobs, static_cast<int>(work.size())));
    if (workers > 1) std::printf("lvla_lifelong: %zu runs on %d worker threads\n", work.size(), workers);
    RunOptions ro{P, pc, vocab, backbone, out, resume, paraphrases, workers > 1, lr_short, lr_long, lr_gate,
                  gate_pool_from_name(gate_pool_arg), !raw_gate_context, temperature, ema_decay,
                  ema_warmup, lr_decay_arg == "cosine", lr_floor, final_eval, train_decoder, state_noise,
                  object_loss, joint_sampling_from_name(joint_sampling_arg), object_loss_decay, lr_lora,
                  aux_targets_from_name(object_loss_targets_arg)};
    std::vector<RunResult> results(work.size());
    std::vector<FinalEval> final_evals(work.size());
    std::unique_ptr<PolicyLearner<float>> video_learner;
    std::string video_learner_method;
    std::vector<std::exception_ptr> errors(work.size());
    std::atomic<std::size_t> next{0};
    auto worker = [&] {
      for (std::size_t k; (k = next++) < work.size();) {
        try {
          std::unique_ptr<PolicyLearner<float>> l;
          results[k] = run_stream(work[k].method, *work[k].sd, ro, work[k].keep_learner, l, &final_evals[k]);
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
    std::map<std::string, std::vector<RunResult>> finished;
    for (RunResult& r : results) finished[r.method].push_back(std::move(r));
    std::string tables;
    if (final_eval) {
      const std::string label = final_eval_label(temperature, P.replan, P.eval_episodes);
      tables = render_final_eval(final_evals, label);
      write_text_atomic(out + "/final_eval_" + label + ".md", tables);
    } else {
    add_folder_runs(out, finished, ro, static_cast<Index>(work.front().sd->order.size()));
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
    write_text_atomic(out + "/runs.json", all_runs.dump(2));
    write_text_atomic(out + "/summary.json", summary.dump(2));
    write_text_atomic(out + "/results.csv", csv);
    const Index T = static_cast<Index>(finished.begin()->second.front().order.size());
    tables = render_tables(finished, T);
    write_text_atomic(out + "/tables.md", tables);
    render_plots(finished, T, out);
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
      ChunkPolicy act = [&](const std::uint8_t* img, const std::string& text, const Vec<float>& st) {
        return video_learner->predict(img, text, st);
      };
      int frame = 0;
      FrameHook hook = [&](const sim::Env& env, int) {
        const sim::CameraFrame f = env.render_agentview(256, 256);
        char name[64];
        std::snprintf(name, sizeof name, "/frame_%05d.png", frame++);
        sim::write_png(vdir + name, f.rgb.data(), 256, 256);
      };
      const double sr = evaluate_task(act, video_task, 1, 123, P.replan, pc.action_frame, env_options(pc, P.layout), hook);
      const bool mp4 = sim::encode_video(vdir, vdir + ".mp4");
      std::printf("video: %d frames in %s%s (episode %s)\n", frame, vdir.c_str(), mp4 ? (" and " + vdir + ".mp4").c_str() : "",
                  sr > 0 ? "succeeded" : "failed");
    }
    std::printf("\n%s\n", tables.c_str());
    const std::string took = format_duration(std::chrono::duration<double>(std::chrono::steady_clock::now() - t_all).count());
    if (final_eval)
      std::printf("lvla_lifelong: final evaluation done in %s. Results in %s/final_eval_%s.md and <run>/final_eval/\n",
                  took.c_str(), out.c_str(), final_eval_label(temperature, P.replan, P.eval_episodes).c_str());
    else
      std::printf("lvla_lifelong: done in %s. Results in %s/ (tables.md, results.csv, summary.json, runs.json, process.png)\n",
                  took.c_str(), out.c_str());
    return 0;
  } catch (const Error& e) {
    std::cerr << "\nlvla_lifelong: " << e.what() << "\n";
    return 2;
  } catch (const nlohmann::json::exception& e) {
    std::cerr << "\nlvla_lifelong: bad results file: " << e.what() << "\n";
    return 2;
  }
}
