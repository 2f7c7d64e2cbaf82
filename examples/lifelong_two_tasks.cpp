// A two-task lifelong stream with LifelongVLA on the shipped frozen backbone: per task, collect
// scripted-expert demonstrations, train the dual-timescale LoRA with replay and distillation,
// then evaluate closed-loop on every task seen so far; prints the accuracy matrix, SR and FOR.
// The reproduction program (apps/lvla_lifelong) does the same with every method, preset and
// option; this is the shortest path through the library. Usage:
//   lifelong_two_tasks [--method lifelong_vla] [--demos 4] [--steps 150] [--episodes 3]
#include <CLI/CLI.hpp>

#include <cstdio>
#include <iostream>

#include "lvla/lvla.hpp"
#include "lvla/sim/sim.hpp"

using namespace lvla;

namespace {

// Every step of `demos` successful expert episodes becomes a sample: image, instruction, state
// and the chunk of the next H actions (the last one repeated past the episode's end).
TaskData<float> collect(const std::string& task, std::int64_t id, int demos, Index horizon, const sim::EnvOptions& eo) {
  sim::Env env(task, eo);
  TaskData<float> data;
  data.task_id = id;
  data.name = task;
  for (std::uint64_t seed = 1000 * static_cast<std::uint64_t>(id); demos > 0; ++seed) {
    sim::ScriptedExpert expert;
    sim::Observation obs = env.reset(seed);
    std::vector<sim::Observation> seen;
    std::vector<Eigen::Matrix<double, 7, 1>> acts;
    sim::StepResult r;
    do {
      acts.push_back(expert.act(env));
      r = env.step(acts.back());
      seen.push_back(std::move(obs));
      obs = r.obs;
    } while (!r.done);
    if (!r.success) continue;  // keep successful demonstrations only
    --demos;
    const Index n = static_cast<Index>(acts.size());
    for (Index t = 0; t < n; ++t) {
      LifelongSample<float> s;
      s.images = seen[static_cast<std::size_t>(t)].agentview_rgb;
      s.instruction = env.instruction();
      s.state = seen[static_cast<std::size_t>(t)].state_vector();
      s.actions.resize(horizon, 7);
      for (Index k = 0; k < horizon; ++k)
        s.actions.row(k) = acts[static_cast<std::size_t>(std::min(t + k, n - 1))].cast<float>().transpose();
      data.samples.push_back(std::move(s));
    }
  }
  return data;
}

// Closed-loop success rate: a chunk per query, its first `replan` actions executed.
double evaluate(Learner<float>& learner, const std::string& task, int episodes, const sim::EnvOptions& eo) {
  sim::Env env(task, eo);
  int ok = 0;
  for (int e = 0; e < episodes; ++e) {
    sim::Observation obs = env.reset(900000 + static_cast<std::uint64_t>(e));
    sim::StepResult r;
    while (!r.done) {
      const Mat<float> chunk = learner.predict(obs.agentview_rgb.data(), env.instruction(), obs.state_vector());
      for (Index k = 0; k < 4 && !r.done; ++k) {
        r = env.step(chunk.row(k).transpose().cast<double>().cwiseMax(-1.0).cwiseMin(1.0));
        obs = r.obs;
      }
    }
    ok += r.success ? 1 : 0;
  }
  return static_cast<double>(ok) / episodes;
}

}  // namespace

int main(int argc, char** argv) {
  std::string method = "lifelong_vla", backbone = LVLA_DATA_DIR "/backbone.safetensors";
  int demos = 4, steps = 150, episodes = 3;
  CLI::App app{"A two-task lifelong stream (press_button, then open_drawer)"};
  app.add_option("--method", method, "a method of lvla::method_names(), e.g. lifelong_vla, er, sft");
  app.add_option("--backbone", backbone, "frozen backbone checkpoint");
  app.add_option("--demos", demos, "demonstrations per task")->check(CLI::Range(1, 1000));
  app.add_option("--steps", steps, "training steps per task")->check(CLI::Range(1, 1000000));
  app.add_option("--episodes", episodes, "evaluation episodes per task")->check(CLI::Range(1, 1000));
  CLI11_PARSE(app, argc, argv);
  try {
    const std::vector<std::string> tasks = {"press_button", "open_drawer"};
    const auto [policy_cfg, tokenizer] = VlaPolicy<float>::read_checkpoint_header(backbone);
    LearnerConfig cfg;  // the paper's defaults: M = 500, c_t = 50, lambda = 1, beta = 0.1
    cfg.batch_current = cfg.batch_replay = 8;
    auto learner = make_learner<float>(method, policy_cfg, tokenizer, cfg, backbone);
    sim::EnvOptions eo;
    eo.image_height = eo.image_width = static_cast<int>(policy_cfg.image_size);
    eo.state_layout = sim::state_layout_for_dim(static_cast<long>(policy_cfg.state_dim));

    const std::size_t n = tasks.size();
    AccuracyMatrix acc(static_cast<Index>(n));
    std::vector<TaskData<float>> data;
    for (std::size_t t = 0; t < n; ++t) {
      data.push_back(collect(tasks[t], static_cast<std::int64_t>(t), demos, policy_cfg.horizon, eo));
      learner->begin_task(data.back());
      StepLosses loss;
      for (int s = 0; s < steps; ++s) loss = learner->train_step();
      learner->end_task();
      std::printf("task %zu (%s): %zu samples, %d steps, last loss %.4f\n", t + 1, tasks[t].c_str(),
                  data.back().samples.size(), steps, loss.total);
      for (std::size_t i = 0; i <= t; ++i) acc.set(static_cast<Index>(t), static_cast<Index>(i), evaluate(*learner, tasks[i], episodes, eo));
    }
    for (std::size_t t = 0; t < n; ++t) {
      std::printf("after task %zu:", t + 1);
      for (std::size_t i = 0; i <= t; ++i) std::printf("  %s %.2f", tasks[i].c_str(), acc.at(static_cast<Index>(t), static_cast<Index>(i)));
      std::printf("\n");
    }
    const MetricsReport m = compute_metrics(acc);
    std::printf("%s: SR %.2f, FOR %.2f (%ld trainable parameters)\n", method.c_str(), m.sr, m.avg_forgetting,
                static_cast<long>(learner->trainable_parameters()));
    return 0;
  } catch (const Error& e) {
    std::cerr << "lifelong_two_tasks: " << e.what() << "\n";
    return 1;
  }
}
