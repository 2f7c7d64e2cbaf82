// Closed-loop evaluation throughput: 16 seeded episodes of one task with the default policy
// config (64x64 camera, width 128, dual LoRA r=16), evaluated one after another on one thread
// (the sequential evaluation: batch 1) and in lock-step with one batched act per round and the
// episodes stepping on 2 threads (batch 16). Both give the same episodes bit for bit (the
// [eval] test); this prints their wall times (medians of 5 alternating repetitions in one
// process) and the ratio, target >= 3x. Episodes are capped at 80 control steps, replan 4.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <vector>

#include "lvla/eval/closed_loop.hpp"
#include "lvla/sim/sim.hpp"

using namespace lvla;

int main() {
  PolicyConfig pc;  // the defaults: the pipeline's policy
  pc.state_dim = sim::state_dim(sim::StateLayout::Pose);
  pc.action_dim = 7;
  pc.adapter.kind = AdapterKind::DualLora;
  pc.adapter.lora.rank = 16;
  pc.adapter.lora.alpha = 16.0;
  const std::string task = sim::task_names(sim::TaskSuite::Lifelong)[0];
  VlaPolicy<float> policy(pc, WordTokenizer::build({sim::find_task(task).instruction}), 1);
  Rng init(2);
  for (auto& g : policy.params().groups()) init.fill_normal(g.value, 0.05);
  sim::EnvOptions eo;
  eo.image_height = eo.image_width = static_cast<int>(pc.image_size);
  eo.max_steps = 80;
  std::vector<std::uint64_t> seeds;
  for (int e = 0; e < 16; ++e) seeds.push_back(500000 + static_cast<std::uint64_t>(e));
  std::vector<double> policy_seconds;  // of the current run: the time inside the policy's calls
  auto run = [&](int batch, int threads) {
    set_num_threads(threads);
    eval::EvalOptions opt;
    opt.batch = batch;
    opt.sampler_seed = 3;
    PolicyWorkspace<float> ws;
    const eval::BatchChunkFn chunks = eval::policy_chunks(policy, ws);
    double in_policy = 0;
    const eval::BatchChunkFn timed = [&](const std::vector<eval::ChunkRequest>& req) {
      const auto t = std::chrono::steady_clock::now();
      std::vector<Mat<float>> out = chunks(req);
      in_policy += std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
      return out;
    };
    const auto t0 = std::chrono::steady_clock::now();
    const std::vector<bool> ok = eval::evaluate_episodes(timed, task, seeds, eo, opt);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    set_num_threads(1);
    policy_seconds.push_back(in_policy);
    return std::make_pair(s, ok);
  };
  std::vector<double> seq, bat, seq_policy, bat_policy;
  bool same = true;
  for (int r = 0; r < 5; ++r) {
    const auto a = run(1, 1);
    seq_policy.push_back(policy_seconds.back());
    const auto b = run(16, 2);
    bat_policy.push_back(policy_seconds.back());
    seq.push_back(a.first);
    bat.push_back(b.first);
    same = same && a.second == b.second;
  }
  auto median = [](std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
  };
  const double ms = median(seq), mb = median(bat);
  std::printf("closed-loop evaluation, 16 episodes x 80 steps of %s (threads supported: %s)\n", task.c_str(),
              threads_supported() ? "yes" : "no");
  std::printf("  sequential (batch 1, 1 thread): %.2f s median, %.2f episodes/s; in the policy %.2f s, in the simulator %.2f s\n",
              ms, 16 / ms, median(seq_policy), ms - median(seq_policy));
  std::printf("  batched (batch 16, 2 threads):  %.2f s median, %.2f episodes/s; in the policy %.2f s, in the simulator %.2f s\n",
              mb, 16 / mb, median(bat_policy), mb - median(bat_policy));
  std::printf("  ratio %.2fx (target >= 3x) -> %s; outcomes equal: %s\n", ms / mb, ms / mb >= 3.0 ? "met" : "MISSED",
              same ? "yes" : "NO");
  return same ? 0 : 1;
}
