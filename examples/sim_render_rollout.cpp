// Renders one scripted-expert rollout of a task as 256x256 PNG frames and, when ffmpeg is
// installed, an mp4 (or GIF) for people to watch.
#include <CLI/CLI.hpp>

#include <iostream>
#include <sys/stat.h>

#include "lvla/sim/sim.hpp"

int main(int argc, char** argv) {
  using namespace lvla::sim;
  std::string task, dir, video, layout_arg = "narrow";
  std::uint64_t seed = 0;
  int size = 256;
  CLI::App app{"Runs the scripted expert of a task from a seed and writes agentview frames OUT_DIR/frame_00000.png "
               "...; with --video and ffmpeg on PATH it also encodes them at 20 fps"};
  app.add_option("--task", task, "task name (sim_collect_demos --help lists them)")->required();
  app.add_option("--dir", dir, "folder of the PNG frames")->required();
  app.add_option("--seed", seed, "episode seed");
  app.add_option("--size", size, "frame side in pixels")->check(CLI::Range(16, 2048));
  app.add_option("--video", video, "also encode FILE.mp4 or FILE.gif (needs ffmpeg)");
  app.add_option("--layout", layout_arg, "initial-state spread: narrow (default, LIBERO-like) or wide")
      ->check(CLI::IsMember({"narrow", "wide"}));
  CLI11_PARSE(app, argc, argv);
  try {
    ::mkdir(dir.c_str(), 0755);
    struct stat st;
    if (::stat(dir.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) throw std::runtime_error("cannot create directory '" + dir + "'");
    EnvOptions o;
    o.render = false;  // frames come from a separate high-resolution camera below
    o.layout = layout_spread_from_name(layout_arg);
    Env env(task, o);
    CpuCamera cam(env.model(), "agentview", size, size);
    env.reset(seed);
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
