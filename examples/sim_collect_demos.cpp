// Collects N scripted-expert demonstrations of one task into an HDF5 file in the LIBERO /
// robomimic layout (data/demo_<i>/actions, data/demo_<i>/obs/<key>, problem_info).
#include <CLI/CLI.hpp>

#include <iostream>

#include <nlohmann/json.hpp>

#include "lvla/sim/sim.hpp"

int main(int argc, char** argv) {
  using namespace lvla::sim;
  std::string task, out, layout_arg = "narrow", drawer_arg = "gap";
  int num = 50, size = 64;
  std::uint64_t seed = 0;
  bool wrist = false, keep = false;
  std::string tasks;
  for (const Task& t : all_tasks()) tasks += "\n  " + t.name + "  \"" + t.instruction + "\"";
  CLI::App app{"Runs the scripted expert of a task for N episodes (seeds S, S+1, ...) and writes the successful ones "
               "to an HDF5 file in the LIBERO / robomimic layout (data/demo_<i>/actions, data/demo_<i>/obs/<key>, "
               "problem_info), with agentview_rgb, optionally eye_in_hand_rgb, and the robot state keys"};
  app.footer("Tasks:" + tasks);
  app.add_option("--task", task, "task name (below)")->required();
  app.add_option("--out", out, "HDF5 file to write (atomically)")->required();
  app.add_option("--num", num, "episodes")->check(CLI::Range(1, 100000));
  app.add_option("--size", size, "camera image side in pixels")->check(CLI::Range(8, 512));
  app.add_option("--seed", seed, "first episode seed");
  app.add_flag("--wrist", wrist, "also record the wrist camera");
  app.add_flag("--keep-failures", keep, "keep the expert's failed episodes too");
  app.add_option("--layout", layout_arg, "initial-state spread: narrow (default, LIBERO-like) or wide")
      ->check(CLI::IsMember({"narrow", "wide"}));
  app.add_option("--drawer-approach", drawer_arg, "how the expert gets behind the drawer handle: gap (default) or "
                 "contact (sim::DrawerApproach)")->check(CLI::IsMember({"gap", "contact"}));
  CLI11_PARSE(app, argc, argv);
  try {
    const LayoutSpread spread = layout_spread_from_name(layout_arg);
    const DrawerApproach drawer = drawer_approach_from_name(drawer_arg);
    EnvOptions o;
    o.image_height = o.image_width = size;
    o.wrist_camera = wrist;
    o.layout = spread;
    o.drawer_approach = drawer;
    Env env(task, o);
    DemoDataset ds;
    ds.instruction = env.instruction();
    nlohmann::json info = {{"problem_name", "lvla_sim"}, {"task", task}, {"language_instruction", ds.instruction}};
    ds.problem_info = info.dump();
    nlohmann::json env_args = {{"env_name", "lvla_xarm7_tabletop"}, {"task", task}, {"image_size", size},
                               {"wrist_camera", wrist}, {"control_hz", kControlHz},
                               {"layout", layout_spread_name(spread)}, {"layout_jitter", o.layout_jitter},
                               {"drawer_approach", drawer_approach_name(drawer)}};
    ds.env_args = env_args.dump();
    int failures = 0;
    for (int i = 0; i < num; ++i) {
      bool ok = false;
      Demo d = collect_expert_demo(env, seed + static_cast<std::uint64_t>(i), &ok);
      if (!ok) ++failures;
      if (ok || keep) ds.demos.push_back(std::move(d));
    }
    write_demo_dataset(out, ds);
    std::cout << "wrote " << ds.demos.size() << " demos of '" << task << "' to " << out << " (" << failures
              << " expert failures" << (keep ? ", kept" : ", dropped") << ")\n";
  } catch (const std::exception& e) {
    std::cerr << "sim_collect_demos: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
