// Measures every scripted expert: success rate and mean episode length over N seeded episodes
// per task (seeds 0 .. N-1), printed as the Markdown table of docs/sim.md, with the task's step
// limit and 1.5x the longest successful episode rounded up to a multiple of 10 (the rule the
// limits follow). `--report tracking` prints instead, per task and expert phase, how far the TCP
// goal of each step lies from the TCP (what the delta action commands) and how far the TCP moves
// in that step, both as mean signed cm per step along x, y and z, and where the TCP ends against
// the step's goal (docs/sim.md, "How the arm follows its goals").
#include <CLI/CLI.hpp>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <string>
#include <vector>

#include "lvla/sim/sim.hpp"

int main(int argc, char** argv) {
  using namespace lvla::sim;
  int episodes = 100;
  std::string only, suite = "all", layout_arg = "narrow", drawer_arg = "gap", report = "success", scenes_arg = "single";
  CLI::App app{"Runs the scripted expert of each task for N seeded episodes (seeds 0..N-1) and prints success rate, "
               "mean / max episode length, the step limit and 1.5x the longest successful episode (rounded up to a "
               "multiple of 10) as Markdown"};
  app.add_option("--episodes", episodes, "episodes per task")->check(CLI::Range(1, 100000));
  app.add_option("--task", only, "one task only (default: every task of --suite)");
  app.add_option("--suite", suite, "lifelong, pretrain or all")->check(CLI::IsMember({"lifelong", "pretrain", "all"}));
  app.add_option("--layout", layout_arg, "initial-state spread: narrow (default, LIBERO-like) or wide")
      ->check(CLI::IsMember({"narrow", "wide"}));
  app.add_option("--drawer-approach", drawer_arg, "how the expert gets behind the drawer handle: gap (default) or "
                 "contact (sim::DrawerApproach)")->check(CLI::IsMember({"gap", "contact"}));
  app.add_option("--scenes", scenes_arg, "single (default: every task on the one tabletop) or multi (each task in its "
                 "scene of four, sim::SceneSet)")->check(CLI::IsMember({"single", "multi"}));
  app.add_option("--report", report, "success (the table) or tracking: per task and expert phase, the mean goal the "
                 "expert's delta sets (goal - TCP), the TCP's motion in the step and TCP - goal after it, in signed cm "
                 "per step along x, y, z")
      ->check(CLI::IsMember({"success", "tracking"}));
  CLI11_PARSE(app, argc, argv);
  try {
    if (!only.empty()) (void)find_task(only);  // validates the name
    const LayoutSpread spread = layout_spread_from_name(layout_arg);
    const DrawerApproach drawer = drawer_approach_from_name(drawer_arg);
    const bool tracking = report == "tracking";
    if (tracking) {
      std::printf("| task | phase | steps | goal - TCP x / y / z (cm) | TCP motion x / y / z (cm) | TCP - goal after x / y / z (cm) |\n");
      std::printf("|---|---|---|---|---|---|\n");
    } else {
      std::printf("| suite | task | expert success | mean steps | max steps | step limit | 1.5 x max steps |\n");
      std::printf("|---|---|---|---|---|---|---|\n");
    }
    for (const Task& t : all_tasks()) {
      if (!only.empty() && t.name != only) continue;
      if (suite == "lifelong" && t.suite != TaskSuite::Lifelong) continue;
      if (suite == "pretrain" && t.suite != TaskSuite::Pretrain) continue;
      EnvOptions o;
      o.render = false;
      o.layout = spread;
      o.drawer_approach = drawer;
      o.scenes = scene_set_from_name(scenes_arg);
      Env env(t, o);
      int ok = 0;
      long steps = 0;
      int longest = 0;
      // tracking: per phase, in order of first use: its steps and the sums of (goal - TCP), the
      // TCP's motion and (TCP - goal after)
      struct PhaseSums {
        std::string name;
        long steps = 0;
        std::array<Vec3, 3> sum{Vec3::Zero(), Vec3::Zero(), Vec3::Zero()};
      };
      std::vector<PhaseSums> phases;
      for (int s = 0; s < episodes; ++s) {
        env.reset(static_cast<std::uint64_t>(s));
        ScriptedExpert expert;
        StepResult r;
        do {
          const Eigen::Matrix<double, 7, 1> a = expert.act(env);
          const Vec3 before = env.scene().tcp_pos(env.data());
          const Vec3 goal = position_goal(before, a.head<3>());
          r = env.step(a);
          if (tracking) {
            const Vec3 after = env.scene().tcp_pos(env.data());
            const std::string phase = expert.phase_name();
            auto it = std::find_if(phases.begin(), phases.end(), [&](const PhaseSums& p) { return p.name == phase; });
            if (it == phases.end()) it = phases.insert(phases.end(), PhaseSums{phase});
            it->steps += 1;
            it->sum[0] += goal - before;
            it->sum[1] += after - before;
            it->sum[2] += after - goal;
          }
        } while (!r.done);
        if (r.success) {
          ++ok;
          steps += r.step;
          longest = std::max(longest, r.step);
        }
      }
      if (tracking) {
        for (const PhaseSums& p : phases) {
          const std::array<Vec3, 3>& v = p.sum;
          const double k = 100.0 / static_cast<double>(p.steps);  // mean, in cm
          std::printf("| %s | %s | %ld | %+.2f / %+.2f / %+.2f | %+.2f / %+.2f / %+.2f | %+.2f / %+.2f / %+.2f |\n",
                      t.name.c_str(), p.name.c_str(), p.steps, k * v[0].x(), k * v[0].y(), k * v[0].z(), k * v[1].x(),
                      k * v[1].y(), k * v[1].z(), k * v[2].x(), k * v[2].y(), k * v[2].z());
        }
        std::fflush(stdout);
        continue;
      }
      const int rule = (3 * longest + 19) / 20 * 10;  // ceil(1.5 x longest / 10) x 10
      std::printf("| %s | %s | %d/%d (%.0f%%) | %.1f | %d | %d | %d |\n",
                  t.suite == TaskSuite::Lifelong ? "lifelong" : "pretrain", t.name.c_str(), ok, episodes,
                  100.0 * ok / episodes, ok ? double(steps) / ok : 0.0, longest, t.max_steps, rule);
      std::fflush(stdout);
    }
  } catch (const std::exception& e) {
    std::cerr << "sim_expert_eval: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
