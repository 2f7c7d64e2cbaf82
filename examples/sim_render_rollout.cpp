// Renders one scripted-expert rollout of a task as 256x256 PNG frames and, when ffmpeg is
// installed, an mp4 (or GIF) for people to watch.
#include <iostream>
#include <sys/stat.h>

#include "lvla/sim/sim.hpp"
#include "sim_cli.hpp"

int main(int argc, char** argv) {
  using namespace lvla::sim;
  try {
    const auto args = sim_cli::parse(argc, argv, {"task", "seed", "dir", "size", "video", "layout"});
    if (args.help || args.values.empty()) {
      std::cout << "usage: sim_render_rollout --task NAME --dir OUT_DIR [--seed S] [--size PX] [--video FILE.mp4|.gif]\n"
                   "                          [--layout narrow|wide]\n"
                   "Runs the scripted expert of task NAME from seed S (default 0) and writes agentview frames\n"
                   "OUT_DIR/frame_00000.png ... (PXxPX, default 256). With --video and ffmpeg on PATH it also\n"
                   "encodes them at 20 fps.\n";
      return args.help ? 0 : 1;
    }
    const std::string task = sim_cli::get_str(args, "task", "");
    const std::string dir = sim_cli::get_str(args, "dir", "");
    if (task.empty() || dir.empty()) throw std::runtime_error("--task and --dir are required (see --help)");
    const long seed = sim_cli::get_int(args, "seed", 0, 0, 1L << 40);
    const int size = static_cast<int>(sim_cli::get_int(args, "size", 256, 16, 2048));
    const std::string video = sim_cli::get_str(args, "video", "");
    ::mkdir(dir.c_str(), 0755);
    struct stat st;
    if (::stat(dir.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) throw std::runtime_error("cannot create directory '" + dir + "'");
    EnvOptions o;
    o.render = false;  // frames come from a separate high-resolution camera below
    o.layout = layout_spread_from_name(sim_cli::get_str(args, "layout", "narrow"));
    Env env(task, o);
    CpuCamera cam(env.model(), "agentview", size, size);
    env.reset(static_cast<std::uint64_t>(seed));
    ScriptedExpert expert;
    int frame = 0;
    write_png(dir + "/" + frame_file_name(frame++), cam.render(env.data()));
    StepResult r;
    do {
      r = env.step(expert.act(env));
      write_png(dir + "/" + frame_file_name(frame++), cam.render(env.data()));
    } while (!r.done);
    std::cout << "task '" << task << "' (\"" << env.instruction() << "\") seed " << seed << ": "
              << (r.success ? "success" : "failure") << " after " << r.step << " steps; " << frame << " frames in "
              << dir << "\n";
    if (!video.empty()) {
      if (encode_video(dir, video, kControlHz)) std::cout << "video: " << video << "\n";
      else std::cout << "ffmpeg not found; PNG frames only\n";
    }
  } catch (const std::exception& e) {
    std::cerr << "sim_render_rollout: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
