// How far the open_drawer expert's aim may be off along x before the task fails.
//
// A policy that misjudges where the drawer is (the front camera sees x as depth) repeats the
// expert's motion around a wrong point. This runs open_drawer's expert with its absolute x aims
// shifted by a bias b (sim::plan_open_drawer's x_bias), for a range of biases and seeded
// episodes, and reports success per bias for both of its ways in (sim::DrawerApproach):
//
//  - `gap`: above the gap between the handle bar and the drawer front, down into it, pull. Every
//    aim is shifted by b.
//  - `contact`: in over the bar at z 0.10, along +x aiming 3 cm beyond the gap so that the drawer
//    front stops the fingers wherever the aim lies, then down 6 mm back from where they stopped
//    and pull as `gap` does. Only the first two aims are shifted by b: the descent is relative to
//    where the front stopped the fingers, and the pull follows the drawer, as a delta-action
//    policy can copy them.
//
// At b = 0 each plan is checked, episode by episode, against the task's ScriptedExpert with the
// same EnvOptions::drawer_approach, so the table measures the experts the demonstrations use.
#include <CLI/CLI.hpp>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include "lvla/io/atomic_file.hpp"
#include "lvla/sim/sim.hpp"

namespace {

using namespace lvla::sim;
struct Episode {
  bool success = false;
  int steps = 0;
};

Episode run_plan(Env& env, std::uint64_t seed, Plan plan) {
  env.reset(seed);
  PlanRunner runner(std::move(plan));
  StepResult r;
  do {
    const Scene& s = env.scene();
    const mjData* d = env.data();
    const Mat3 R = s.tcp_rot(d);
    const ExpertView view{s, d, env.task_state(), s.tcp_pos(d), R, tool_yaw(R)};
    r = env.step(runner.act(view));
  } while (!r.done);
  return {r.success, r.step};
}

Episode run_library_expert(Env& env, std::uint64_t seed) {
  env.reset(seed);
  ScriptedExpert expert;
  StepResult r;
  do r = env.step(expert.act(env));
  while (!r.done);
  return {r.success, r.step};
}

}  // namespace

int main(int argc, char** argv) {
  int episodes = 10, points = 10;
  long max_mm = 25;
  std::string out;
  CLI::App app{"Runs open_drawer's expert with its x aims shifted by a bias b for 2P+1 biases from -M to +M mm "
               "(narrow layout, seeds 0..N-1) and prints success per bias for both of the expert's drawer approaches "
               "(sim::DrawerApproach; gap: above the gap between handle bar and front, down, pull; contact: along +x "
               "at z 0.10 until the front stops the fingers, then down 6 mm back from there and pull). At b = 0 each "
               "is checked against the task's expert, episode by episode"};
  app.add_option("--episodes", episodes, "episodes per bias")->check(CLI::Range(1, 100000));
  app.add_option("--max-bias-mm", max_mm, "largest bias M in mm")->check(CLI::Range(0L, 100L));
  app.add_option("--points", points, "biases on each side of 0: P")->check(CLI::Range(1, 1000));
  app.add_option("--out", out, "also write the table as JSON (atomically)");
  CLI11_PARSE(app, argc, argv);
  try {
    const DrawerApproach approaches[2] = {DrawerApproach::Gap, DrawerApproach::Contact};
    EnvOptions o;
    o.render = false;
    Env env(find_task("open_drawer"), o);
    // the plans at b = 0 must be the experts of the demonstrations
    for (DrawerApproach a : approaches) {
      EnvOptions oa = o;
      oa.drawer_approach = a;
      Env lib_env(find_task("open_drawer"), oa);
      for (int e = 0; e < episodes; ++e) {
        const Episode lib = run_library_expert(lib_env, static_cast<std::uint64_t>(e));
        const Episode plan = run_plan(env, static_cast<std::uint64_t>(e), plan_open_drawer(a, 0.0));
        if (lib.success != plan.success || lib.steps != plan.steps)
          throw std::runtime_error(std::string("plan_open_drawer(") + drawer_approach_name(a) +
                                   ", 0) is not the task's expert (episode " + std::to_string(e) + ": " +
                                   std::to_string(plan.steps) + " steps against " + std::to_string(lib.steps) + ")");
      }
    }

    std::ostringstream json;
    json << "{\n  \"task\": \"open_drawer\",\n  \"episodes\": " << episodes << ",\n  \"first_seed\": 0,\n  \"rows\": [";
    std::printf("| x bias (mm) | gap: success | gap: mean steps | contact: success | contact: mean steps |\n");
    std::printf("|---|---|---|---|---|\n");
    for (int i = -points; i <= points; ++i) {
      const double b_mm = static_cast<double>(max_mm) * i / points;
      const double b = b_mm / 1000.0;
      int ok[2] = {0, 0};
      long steps[2] = {0, 0};
      for (int e = 0; e < episodes; ++e) {
        for (int k = 0; k < 2; ++k) {
          const Episode r = run_plan(env, static_cast<std::uint64_t>(e), plan_open_drawer(approaches[k], b));
          if (r.success) {
            ++ok[k];
            steps[k] += r.steps;
          }
        }
      }
      const auto mean = [](long s, int n) { return n ? static_cast<double>(s) / n : 0.0; };
      std::printf("| %+.1f | %d/%d | %.1f | %d/%d | %.1f |\n", b_mm, ok[0], episodes, mean(steps[0], ok[0]), ok[1], episodes,
                  mean(steps[1], ok[1]));
      std::fflush(stdout);
      json << (i == -points ? "\n" : ",\n") << "    {\"bias_mm\": " << b_mm << ", \"gap_success\": " << ok[0]
           << ", \"gap_mean_steps\": " << mean(steps[0], ok[0]) << ", \"contact_success\": " << ok[1]
           << ", \"contact_mean_steps\": " << mean(steps[1], ok[1]) << "}";
    }
    json << "\n  ]\n}\n";
    if (!out.empty()) {
      const std::filesystem::path p(out);
      if (p.has_parent_path()) std::filesystem::create_directories(p.parent_path());
      lvla::write_file_atomic(out, json.str(), "--out");
      std::printf("written: %s\n", out.c_str());
    }
  } catch (const std::exception& e) {
    std::cerr << "sim_drawer_tolerance: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
