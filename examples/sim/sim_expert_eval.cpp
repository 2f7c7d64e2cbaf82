// Measures every scripted expert: success rate and mean episode length over N seeded episodes
// per task (seeds 0 .. N-1), printed as the Markdown table of docs/sim.md, with the task's step
// limit and 1.5x the longest successful episode rounded up to a multiple of 10 (the rule the
// limits follow).
#include <chrono>
#include <cstdio>
#include <iostream>

#include "lvla/sim/sim.hpp"
#include "sim_cli.hpp"

int main(int argc, char** argv) {
  using namespace lvla::sim;
  try {
    const auto args = sim_cli::parse(argc, argv, {"episodes", "task", "suite", "layout", "approach"});
    if (args.help) {
      std::cout << "usage: sim_expert_eval [--episodes N] [--task NAME] [--suite lifelong|pretrain|all] [--layout narrow|wide]\n"
                   "                       [--approach fast|smooth]\n"
                   "Runs the scripted expert of each task for N seeded episodes (seeds 0..N-1, default 100)\n"
                   "and prints success rate, mean / max episode length, the step limit and 1.5x the longest\n"
                   "successful episode (rounded up to a multiple of 10) as Markdown. --layout picks the initial-state\n"
                   "spread (default narrow: LIBERO-like jitter around each task's nominal layout); --approach how the\n"
                   "expert travels to above a cube or a destination (default fast; see sim::ExpertApproach).\n";
      return 0;
    }
    const int episodes = static_cast<int>(sim_cli::get_int(args, "episodes", 100, 1, 100000));
    const std::string only = sim_cli::get_str(args, "task", "");
    const std::string suite = sim_cli::get_str(args, "suite", "all");
    if (suite != "all" && suite != "lifelong" && suite != "pretrain")
      throw std::runtime_error("--suite must be lifelong, pretrain or all, got '" + suite + "'");
    if (!only.empty()) (void)find_task(only);  // validates the name
    const LayoutSpread spread = layout_spread_from_name(sim_cli::get_str(args, "layout", "narrow"));
    const ExpertApproach approach = expert_approach_from_name(sim_cli::get_str(args, "approach", "fast"));
    std::printf("| suite | task | expert success | mean steps | max steps | step limit | 1.5 x max steps |\n");
    std::printf("|---|---|---|---|---|---|---|\n");
    for (const Task& t : all_tasks()) {
      if (!only.empty() && t.name != only) continue;
      if (suite == "lifelong" && t.suite != TaskSuite::Lifelong) continue;
      if (suite == "pretrain" && t.suite != TaskSuite::Pretrain) continue;
      EnvOptions o;
      o.render = false;
      o.layout = spread;
      o.expert_approach = approach;
      Env env(t, o);
      int ok = 0;
      long steps = 0;
      int longest = 0;
      for (int s = 0; s < episodes; ++s) {
        env.reset(static_cast<std::uint64_t>(s));
        ScriptedExpert expert;
        StepResult r;
        do {
          r = env.step(expert.act(env));
        } while (!r.done);
        if (r.success) {
          ++ok;
          steps += r.step;
          longest = std::max(longest, r.step);
        }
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
