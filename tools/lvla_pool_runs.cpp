// Pools finished lvla_lifelong runs from several result folders (e.g. one per task order, or
// several machines' sweeps) and ranks methods on them: each method's SR with a bootstrap
// interval over runs and episodes, and for each pair the SR difference with the paired bootstrap
// interval and its verdict (lvla/lifelong/intervals.hpp, as the tables of one folder do). A unit
// of the bootstrap is one (folder, seed): the methods of a folder share its task order, seeds and
// episodes, so their outcomes pair episode by episode; a (folder, seed) that lacks one of the
// methods, or where one of them is still unfinished (e.g. a sweep that is still running), is
// left out and named with its reason. Runs of one method must agree in every recorded setting
// (apps/run_settings.hpp) but the order; the last evaluation's per-episode outcomes are needed
// (runs made before they were recorded are refused). With --arm instead, each arm is one
// method's runs in one folder under a label of its own (e.g. LifelongVLA with two settings, or
// runs of several methods made in separate folders) and a unit is a seed: the arms must share
// their seeds' task orders and episodes. A folder may be a group of folders joined by '+' that
// hold one sweep between them (its methods run in separate calls). Writes a JSON report
// atomically.
#include <CLI/CLI.hpp>

#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <set>
#include <sstream>

#include "lvla/lifelong/intervals.hpp"
#include "pipeline.hpp"
#include "run_settings.hpp"

using namespace lvla;
using namespace lvla_pipeline;

namespace {

struct PooledRun {
  std::string folder, file;
  std::uint64_t seed = 0;
  std::vector<std::string> order;
  RunSettings settings;
  std::vector<std::vector<std::uint8_t>> outcomes;  // per task of the order, per episode
  int completed = 0;  // tasks finished; an unfinished run is left out of the pool and named
  bool finished() const { return completed == static_cast<int>(order.size()); }
};

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

// The runs of `method` in `folder` (none when the folder has no such run), finished or not (an
// unfinished one carries no outcomes); throws lvla::Error for a run that is damaged or, finished,
// has no per-episode outcomes.
std::vector<PooledRun> folder_runs(const std::string& folder, const std::string& method) {
  std::vector<PooledRun> out;
  const std::filesystem::path runs = std::filesystem::path(folder) / "runs";
  LVLA_CHECK(std::filesystem::is_directory(runs), "--runs: '", folder, "' has no runs/ folder (an lvla_lifelong --out)");
  const std::string prefix = method + "_seed";
  for (const auto& entry : std::filesystem::directory_iterator(runs)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind(prefix, 0) != 0 || name.find_first_not_of("0123456789", prefix.size()) != std::string::npos ||
        name.size() == prefix.size())
      continue;
    const std::string file = (entry.path() / "run.json").string();
    if (!std::filesystem::exists(file)) continue;  // started, nothing recorded yet
    std::ifstream f(file);
    nlohmann::json j;
    try {
      f >> j;
    } catch (const std::exception& e) {
      throw Error(detail::cat(file, " is not valid JSON: ", e.what()));
    }
    PooledRun r;
    r.folder = folder;
    r.file = file;
    try {
      LVLA_CHECK(j.at("method").get<std::string>() == method, "it is a run of '", j.at("method").get<std::string>(), "'");
      r.seed = j.at("seed").get<std::uint64_t>();
      r.order = j.at("order").get<std::vector<std::string>>();
      r.completed = j.at("completed_tasks").get<int>();
      LVLA_CHECK(r.completed >= 0 && r.completed <= static_cast<int>(r.order.size()), "completed_tasks is ",
                 r.completed, " for ", r.order.size(), " tasks");
      r.settings = read_run_settings(j);
      if (!r.finished()) {
        out.push_back(std::move(r));
        continue;
      }
      LVLA_CHECK(j.contains("final_episode_success"), "it records no per-episode outcomes of its last evaluation "
                 "(a run made before they were recorded); evaluate it again with lvla_lifelong --final-eval");
      const auto strings = j.at("final_episode_success").get<std::vector<std::string>>();
      LVLA_CHECK(strings.size() == r.order.size(), "final_episode_success has ", strings.size(), " entries for ",
                 r.order.size(), " tasks");
      for (const std::string& s : strings) {
        LVLA_CHECK(!s.empty() && s.find_first_not_of("01") == std::string::npos,
                   "final_episode_success holds '", s, "', not a string of 0 and 1");
        std::vector<std::uint8_t> ep;
        for (char c : s) ep.push_back(c == '1' ? 1 : 0);
        r.outcomes.push_back(std::move(ep));
      }
    } catch (const nlohmann::json::exception& e) {
      throw Error(detail::cat(file, ": ", e.what()));
    } catch (const Error& e) {
      throw Error(detail::cat(file, ": ", e.what()));
    }
    out.push_back(std::move(r));
  }
  return out;
}

// The runs of `method` in a folder group: one folder, or several joined by '+' that together
// hold one sweep (e.g. its methods run in two calls with separate --out folders); a seed may
// come from one folder of the group only.
std::vector<PooledRun> group_runs(const std::string& group, const std::string& method) {
  std::vector<PooledRun> out;
  std::stringstream ss(group);
  for (std::string folder; std::getline(ss, folder, '+');) {
    LVLA_CHECK(!folder.empty(), "'", group, "': an empty folder name in a '+' group");
    for (PooledRun& r : folder_runs(folder, method)) {
      for (const PooledRun& o : out)
        LVLA_CHECK(o.seed != r.seed, "'", group, "' has ", method, " seed ", r.seed, " twice (", o.file,
                   o.finished() ? "" : ", unfinished,", " and ", r.file, r.finished() ? "" : ", unfinished",
                   "): a seed may come from one folder of a '+' group only (remove the copy not to pool)");
      out.push_back(std::move(r));
    }
  }
  return out;
}

std::string pct(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.1f", 100 * v);
  return b;
}
std::string signed_pct(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%+.1f", 100 * v);
  return b;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Pool finished lvla_lifelong runs from several result folders (e.g. one per task order) and rank "
               "methods: SR with bootstrap intervals over runs and episodes, and paired differences with verdicts"};
  std::string runs_arg, methods_arg, out;
  std::vector<std::string> arm_args;
  int resamples = 4000;
  std::uint64_t seed = 0;
  CLI::Option* runs_opt = app.add_option("--runs", runs_arg, "comma-separated lvla_lifelong --out folders; a unit's "
                                         "folder may be several joined by '+' that hold one sweep between them (e.g. "
                                         "results/a+results/b,results/c: the methods of a and b must share every "
                                         "setting, checked, and so their seeds' order and episodes; a folder whose name "
                                         "has a '+' is read as such a group)");
  CLI::Option* methods_opt = app.add_option("--methods", methods_arg, "comma-separated methods, at least 1 (pairs need 2)");
  app.add_option("--arm", arm_args, "instead of --runs and --methods: LABEL=FOLDER:METHOD, one arm, paired with the "
                 "others by seed (repeat it; e.g. mean=results/a:lifelong_vla sum=results/b:lifelong_vla; FOLDER may be a '+' "
                 "group as in --runs)")
      ->excludes(runs_opt)->excludes(methods_opt);
  app.add_option("--out", out, "JSON report to write (atomically)");
  app.add_option("--resamples", resamples, "bootstrap resamples")->check(CLI::Range(100, 10000000));
  app.add_option("--seed", seed, "seed of the bootstrap");
  CLI11_PARSE(app, argc, argv);
  try {
    const bool arms = !arm_args.empty();
    std::vector<std::string> folders, methods;  // with --arm: methods are the labels, one column per arm
    std::map<std::string, std::pair<std::string, std::string>> arm_of;  // label -> (folder, method)
    if (arms) {
      for (const std::string& a : arm_args) {
        const std::size_t eq = a.find('='), colon = a.rfind(':');
        LVLA_CHECK(eq != std::string::npos && colon != std::string::npos && eq > 0 && colon > eq + 1 &&
                       colon + 1 < a.size(), "--arm '", a, "': expected LABEL=FOLDER:METHOD");
        const std::string label = a.substr(0, eq);
        LVLA_CHECK(!arm_of.count(label), "--arm: the label '", label, "' is given twice");
        arm_of[label] = {a.substr(eq + 1, colon - eq - 1), a.substr(colon + 1)};
        methods.push_back(label);
      }
      folders = {"arms"};
    } else {
      LVLA_CHECK(runs_opt->count() && methods_opt->count(), "pass --runs and --methods, or --arm (one per arm)");
      folders = split_list(runs_arg);
      methods = split_list(methods_arg);
    }
    LVLA_CHECK(!folders.empty(), "--runs: no folder given");
    LVLA_CHECK(!methods.empty(), "--methods: no method given");
    // per method (arm), its runs by (folder index, seed); an arm's runs all under folder index 0
    std::map<std::string, std::map<std::pair<std::size_t, std::uint64_t>, PooledRun>> by_method;
    for (const std::string& m : methods) {
      const PooledRun* ref = nullptr;
      const std::string method = arms ? arm_of[m].second : m;
      const MethodSpec spec = method_spec(method);  // an unknown name says which are known
      const std::vector<std::string> sources = arms ? std::vector<std::string>{arm_of[m].first} : folders;
      for (std::size_t f = 0; f < sources.size(); ++f)
        for (PooledRun& r : group_runs(sources[f], method)) {
          auto key = std::make_pair(f, r.seed);
          by_method[m][key] = std::move(r);
        }
      for (const auto& kv : by_method[m]) {
        if (!ref) {
          ref = &kv.second;
          continue;
        }
        const std::string d = first_difference(kv.second.settings, ref->settings, true,
                                               spec.adapter == AdapterKind::DualLora, spec.distill != DistillKind::None);
        LVLA_CHECK(d.empty(), kv.second.file, " was run with ", d.substr(0, d.find(" (this call")), ", ", ref->file,
                   " otherwise: runs of one method must agree in every setting but the task order to be pooled");
      }
      bool any_finished = false;
      for (const auto& kv : by_method[m]) any_finished = any_finished || kv.second.finished();
      LVLA_CHECK(any_finished, "no finished run of '", method, "' in ", arms ? arm_of[m].first : runs_arg,
                 by_method[m].empty() ? "" : " (its runs there are unfinished: finish them with lvla_lifelong --resume)");
    }
    // the units every method has
    std::vector<std::pair<std::size_t, std::uint64_t>> units;
    std::vector<std::string> left_out;
    nlohmann::json unfinished = nlohmann::json::array();  // the unfinished runs of the units left out
    std::set<std::pair<std::size_t, std::uint64_t>> all;
    for (const auto& mv : by_method)
      for (const auto& kv : mv.second) all.insert(kv.first);
    for (const auto& u : all) {
      std::string why;  // what keeps the unit out: a method without a run there, or an unfinished one
      for (const std::string& m : methods) {
        const auto it = by_method[m].find(u);
        if (it == by_method[m].end())
          why += detail::cat(why.empty() ? "" : ", ", "no ", m);
        else if (!it->second.finished()) {
          why += detail::cat(why.empty() ? "" : ", ", m, " unfinished (", it->second.completed, " of ",
                             it->second.order.size(), " tasks)");
          nlohmann::json e = {{"folder", arms ? arm_of[m].first : folders[u.first]}, {"seed", u.second},
                              {"method", arms ? arm_of[m].second : m}, {"file", it->second.file},
                              {"completed_tasks", it->second.completed}, {"tasks", it->second.order.size()}};
          if (arms) e["arm"] = m;
          unfinished.push_back(std::move(e));
        }
      }
      if (why.empty()) units.push_back(u);
      else left_out.push_back(detail::cat(arms ? std::string() : folders[u.first] + " ", "seed ", u.second, " (", why, ")"));
    }
    LVLA_CHECK(!units.empty(), "no (folder, seed) has a finished run of every method in --methods");
    for (const auto& u : units) {
      const PooledRun& a = by_method[methods[0]][u];
      for (const std::string& m : methods) {
        const PooledRun& b = by_method[m][u];
        LVLA_CHECK(b.order == a.order, b.file, " has another task order than ", a.file,
                   ": the methods of one folder and seed must share it");
        if (!arms) {
          // the methods of one unit come from one sweep: every setting they all have agrees (the
          // steps of a stage, and with them the rate decay's, are each method's own: Joint's)
          RunSettings bs = b.settings;
          bs.steps_per_stage = a.settings.steps_per_stage;
          bs.lr_decay_steps = a.settings.lr_decay_steps;
          const std::string d = first_difference(bs, a.settings, true, false, false);
          LVLA_CHECK(d.empty(), b.file, " was run with ", d.substr(0, d.find(" (this call")), ", ", a.file,
                     " otherwise: the methods of one (folder, seed) must come from one sweep to be paired");
        }
        for (std::size_t t = 0; t < a.outcomes.size(); ++t)
          LVLA_CHECK(b.outcomes[t].size() == a.outcomes[t].size(), b.file, " has ", b.outcomes[t].size(),
                     " episodes of task ", t + 1, ", ", a.file, " ", a.outcomes[t].size(), ": they must share them");
      }
    }
    std::map<std::string, EpisodeOutcomes> outcomes;
    for (const std::string& m : methods)
      for (const auto& u : units) outcomes[m].push_back(by_method[m][u].outcomes);

    nlohmann::json report;
    report["folders"] = folders;
    report["methods"] = methods;
    report["units"] = nlohmann::json::array();
    for (const auto& u : units) report["units"].push_back({{"folder", folders[u.first]}, {"seed", u.second}});
    report["left_out"] = left_out;
    report["unfinished"] = unfinished;
    if (arms)
      for (const auto& kv : arm_of) report["arms"][kv.first] = kv.second.first + ":" + kv.second.second;
    report["resamples"] = resamples;
    report["seed"] = seed;
    const std::string left_note = left_out.empty() ? "" : detail::cat(" (", left_out.size(), " left out, ", unfinished.size(),
                                                                      " unfinished run(s) among them: see below)");
    if (arms)
      std::printf("lvla_pool_runs: %zu arm(s), %zu seed(s) with a run of every arm%s\n\n", methods.size(), units.size(),
                  left_note.c_str());
    else
      std::printf("lvla_pool_runs: %zu folder(s), %zu (folder, seed) unit(s) with every method%s\n\n", folders.size(),
                  units.size(), left_note.c_str());
    const std::size_t columns = arms ? 0 : folders.size();  // per-folder SR columns
    std::printf("| %s | units | SR | 95 %% interval |", arms ? "Arm" : "Method");
    for (std::size_t f = 0; f < columns; ++f) std::printf(" %s |", folders[f].c_str());
    std::printf("\n|---|---|---|---|");
    for (std::size_t f = 0; f < columns; ++f) std::printf("---|");
    std::printf("\n");
    report["sr"] = nlohmann::json::object();
    for (const std::string& m : methods) {
      const Interval ci = bootstrap_sr(outcomes[m], resamples, seed);
      std::printf("| %s | %zu | %s | [%s, %s] |", m.c_str(), units.size(), pct(ci.estimate).c_str(), pct(ci.lo).c_str(),
                  pct(ci.hi).c_str());
      nlohmann::json per_folder = nlohmann::json::object();
      for (std::size_t f = 0; f < columns; ++f) {
        double sum = 0;
        int n = 0;
        for (std::size_t k = 0; k < units.size(); ++k) {
          if (units[k].first != f) continue;
          double sr = 0;
          for (const auto& ep : outcomes[m][k]) {
            double s = 0;
            for (std::uint8_t v : ep) s += v;
            sr += s / static_cast<double>(ep.size());
          }
          sum += sr / static_cast<double>(outcomes[m][k].size());
          ++n;
        }
        std::printf(" %s |", n ? pct(sum / n).c_str() : "-");
        per_folder[folders[f]] = n ? nlohmann::json(sum / n) : nlohmann::json(nullptr);
      }
      std::printf("\n");
      report["sr"][m] = {{"estimate", ci.estimate}, {"interval", {ci.lo, ci.hi}}, {"per_folder", per_folder}};
    }
    report["differences"] = nlohmann::json::array();
    if (methods.size() > 1) {
      std::printf(arms ? "\nSR difference (points), paired on the same seeds and episodes:\n\n"
                       : "\nSR difference (points), paired on the same (folder, seed) units and episodes:\n\n");
      std::printf("| Pair | difference | 95 %% interval | verdict |\n|---|---|---|---|\n");
      for (std::size_t i = 0; i < methods.size(); ++i)
        for (std::size_t k = i + 1; k < methods.size(); ++k) {
          const Interval d = paired_bootstrap_sr_difference(outcomes[methods[i]], outcomes[methods[k]], resamples, seed);
          const std::string verdict = !d.excludes_zero() ? "not decided"
                                      : (d.lo > 0 ? methods[i] + " ahead" : methods[k] + " ahead");
          std::printf("| %s - %s | %s | [%s, %s] | %s |\n", methods[i].c_str(), methods[k].c_str(),
                      signed_pct(d.estimate).c_str(), signed_pct(d.lo).c_str(), signed_pct(d.hi).c_str(), verdict.c_str());
          report["differences"].push_back({{"pair", {methods[i], methods[k]}}, {"difference", d.estimate},
                                           {"interval", {d.lo, d.hi}}, {"verdict", verdict}});
        }
    }
    if (!left_out.empty()) {
      std::printf("\nLeft out (not every %s has a finished run there):", arms ? "arm" : "method");
      for (const std::string& s : left_out) std::printf(" %s;", s.c_str());
      std::printf("\n");
    }
    if (!out.empty()) {
      write_text_atomic(out, report.dump(1) + "\n");
      std::printf("\nReport in %s\n", out.c_str());
    }
  } catch (const std::exception& e) {
    std::cerr << "lvla_pool_runs: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
