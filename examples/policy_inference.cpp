// Policy inference from the shipped backbone: load a checkpoint, build the simulator the policy
// was trained for, run one closed-loop episode (a chunk of actions per query, executed open-loop
// for `--replan` steps) and time act(). Usage:
//   policy_inference [--policy data/backbone.safetensors] [--task pick_up_red_cube] [--seed 0]
#include <CLI/CLI.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <memory>
#include <vector>

#include "lvla/lvla.hpp"
#include "lvla/sim/sim.hpp"

using namespace lvla;

int main(int argc, char** argv) {
  std::string path = LVLA_DATA_DIR "/backbone.safetensors", task = "pick_up_red_cube";
  std::uint64_t seed = 0;
  int replan = 4;
  CLI::App app{"Closed-loop inference of a saved lvla policy on one simulator task"};
  app.add_option("--policy", path, "policy checkpoint (.safetensors)");
  app.add_option("--task", task, "task name (sim_collect_demos --help lists them)");
  app.add_option("--seed", seed, "episode seed");
  app.add_option("--replan", replan, "actions executed per chunk")->check(CLI::Range(1, 64));
  CLI11_PARSE(app, argc, argv);
  try {
    // 1. The checkpoint holds its config and vocabulary: from_checkpoint builds the matching
    //    policy and loads it.
    const std::unique_ptr<VlaPolicy<float>> loaded = VlaPolicy<float>::from_checkpoint(path);
    VlaPolicy<float>& policy = *loaded;
    const PolicyConfig& config = policy.config();
    LVLA_CHECK(config.cameras == 1, "policy_inference: this example feeds one camera; ", path, " reads ",
               config.cameras);

    // 2. The environment renders what the policy reads: its image size and robot state.
    sim::EnvOptions env_opt;
    env_opt.image_height = env_opt.image_width = static_cast<int>(config.image_size);
    env_opt.state_layout = sim::state_layout_for_dim(static_cast<long>(config.state_dim));
    sim::Env env(task, env_opt);

    // 3. One episode: query a chunk (H, 7) every `replan` steps.
    PolicyWorkspace<float> ws;
    Rng rng(seed);
    const TextTokens text = policy.encode_text(env.instruction());
    sim::Observation obs = env.reset(seed);
    std::vector<double> ms;
    sim::StepResult r;
    r.done = false;
    while (!r.done) {
      const auto t0 = std::chrono::steady_clock::now();
      const Mat<float> chunk = policy.act(obs.agentview_rgb.data(), text, obs.state_vector(), rng, ws);
      ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      for (Index k = 0; k < std::min<Index>(replan, chunk.rows()) && !r.done; ++k) {
        Eigen::Matrix<double, 7, 1> a = chunk.row(k).head<7>().transpose().cast<double>();
        r = env.step(a.cwiseMax(-1.0).cwiseMin(1.0));
        obs = r.obs;
      }
    }
    std::sort(ms.begin(), ms.end());
    std::printf("policy_inference: '%s' (\"%s\"), seed %llu: %s after %d steps\n", task.c_str(),
                env.instruction().c_str(), static_cast<unsigned long long>(seed), r.success ? "success" : "failure",
                r.step);
    std::printf("act(): %zu calls, median %.2f ms per chunk of %ld actions (%d denoising steps)\n", ms.size(),
                ms[ms.size() / 2], static_cast<long>(config.horizon), policy.inference_steps());
    return 0;
  } catch (const Error& e) {
    std::cerr << "policy_inference: " << e.what() << "\n";
    return 1;
  }
}
