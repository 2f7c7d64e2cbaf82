// Collects N scripted-expert demonstrations of one task into an HDF5 file in the LIBERO /
// robomimic layout (data/demo_<i>/actions, data/demo_<i>/obs/<key>, problem_info).
#include <iostream>

#include <nlohmann/json.hpp>

#include "lvla/sim/sim.hpp"
#include "sim_cli.hpp"

int main(int argc, char** argv) {
  using namespace lvla::sim;
  try {
    const auto args = sim_cli::parse(argc, argv, {"task", "num", "out", "size", "seed", "wrist", "keep-failures", "layout", "approach", "drawer-approach"});
    if (args.help || args.values.empty()) {
      std::cout << "usage: sim_collect_demos --task NAME --out FILE.hdf5 [--num N] [--size PX] [--seed S]\n"
                   "                         [--wrist 0|1] [--keep-failures 0|1] [--layout narrow|wide]\n"
                   "                         [--approach fast|smooth] [--drawer-approach gap|contact]\n"
                   "Runs the scripted expert of task NAME for N episodes (default 50; seeds S, S+1, ...) and\n"
                   "writes the successful ones to FILE.hdf5 with agentview_rgb (PXxPX, default 64),\n"
                   "optionally eye_in_hand_rgb, and the robot state keys. --layout is the initial-state spread\n"
                   "(default narrow: LIBERO-like jitter around the task's nominal layout); --approach how the expert\n"
                   "travels to above a cube or a destination (default fast; see sim::ExpertApproach); --drawer-approach how it\n"
                   "gets behind the drawer handle to open the drawer (default gap; see sim::DrawerApproach).\nTasks:\n";
      for (const Task& t : all_tasks()) std::cout << "  " << t.name << "  \"" << t.instruction << "\"\n";
      return args.help ? 0 : 1;
    }
    const std::string task = sim_cli::get_str(args, "task", "");
    const std::string out = sim_cli::get_str(args, "out", "");
    if (task.empty() || out.empty()) throw std::runtime_error("--task and --out are required (see --help)");
    const int num = static_cast<int>(sim_cli::get_int(args, "num", 50, 1, 100000));
    const int size = static_cast<int>(sim_cli::get_int(args, "size", 64, 8, 512));
    const long seed = sim_cli::get_int(args, "seed", 0, 0, 1L << 40);
    const bool wrist = sim_cli::get_int(args, "wrist", 0, 0, 1) != 0;
    const bool keep = sim_cli::get_int(args, "keep-failures", 0, 0, 1) != 0;
    const LayoutSpread spread = layout_spread_from_name(sim_cli::get_str(args, "layout", "narrow"));
    const ExpertApproach approach = expert_approach_from_name(sim_cli::get_str(args, "approach", "fast"));
    const DrawerApproach drawer = drawer_approach_from_name(sim_cli::get_str(args, "drawer-approach", "gap"));
    EnvOptions o;
    o.image_height = o.image_width = size;
    o.wrist_camera = wrist;
    o.layout = spread;
    o.expert_approach = approach;
    o.drawer_approach = drawer;
    Env env(task, o);
    DemoDataset ds;
    ds.instruction = env.instruction();
    nlohmann::json info = {{"problem_name", "lvla_sim"}, {"task", task}, {"language_instruction", ds.instruction}};
    ds.problem_info = info.dump();
    nlohmann::json env_args = {{"env_name", "lvla_xarm7_tabletop"}, {"task", task}, {"image_size", size},
                               {"wrist_camera", wrist}, {"control_hz", kControlHz},
                               {"layout", layout_spread_name(spread)}, {"layout_jitter", o.layout_jitter},
                               {"expert_approach", expert_approach_name(approach)},
                               {"drawer_approach", drawer_approach_name(drawer)}};
    ds.env_args = env_args.dump();
    int failures = 0;
    for (int i = 0; i < num; ++i) {
      bool ok = false;
      Demo d = collect_expert_demo(env, static_cast<std::uint64_t>(seed + i), &ok);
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
