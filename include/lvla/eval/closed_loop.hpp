// Closed-loop evaluation of a chunking policy on tasks of the simulator: seeded episodes (of one
// task or of several) that advance in lock-step, one batched policy call for all episodes that
// need a new chunk.
//
// Every episode has its own environment seed and its own sampler (an Rng seeded from the
// evaluation's sampler seed and the episode's seed), and a VlaPolicy's batched act gives each
// observation the bits its lone act() gives (VlaPolicy::act_batch). An episode's actions, and so
// its outcome, are therefore the same whether it runs alone (batch 1) or with any others: the
// batch is a speed setting, not part of the result.
//
// Module `eval`: the bridge between the simulator (lvla::sim) and the policy (lvla::VlaPolicy);
// the only module that depends on both.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "lvla/core/rng.hpp"
#include "lvla/core/threads.hpp"
#include "lvla/policy/temporal_ensemble.hpp"
#include "lvla/policy/vla_policy.hpp"
#include "lvla/sim/env.hpp"

namespace lvla::eval {

using sim::Env;
using sim::EnvOptions;
using sim::Observation;
using sim::StepResult;

/// \brief The policy's camera input of an observation: the agentview image, followed by the
/// wrist image when the environment renders one (cameras * H * W * 3 bytes, HWC each).
inline std::vector<std::uint8_t> camera_images(const Observation& obs) {
  const std::size_t a = obs.agentview_rgb.size(), w = obs.wrist_rgb.size();
  std::vector<std::uint8_t> v(a + w);
  if (a) std::memcpy(v.data(), obs.agentview_rgb.data(), a);
  if (w) std::memcpy(v.data() + a, obs.wrist_rgb.data(), w);
  return v;
}

/// \brief One episode's request for an action chunk.
struct ChunkRequest {
  const std::uint8_t* images = nullptr;     ///< camera_images() of the episode's observation
  std::size_t image_bytes = 0;              ///< bytes at `images` (cameras x height x width x 3)
  const std::string* instruction = nullptr; ///< the task's instruction (EnvOptions' variant)
  Eigen::VectorXf state;                    ///< Observation::state_vector()
  Rng* rng = nullptr;                       ///< the episode's own sampler
  std::size_t episode = 0;                  ///< index of the episode in evaluate_episodes' seeds
};

/// \brief Returns one chunk (H, 7), in the simulator's action units, per request, in order.
using BatchChunkFn = std::function<std::vector<Mat<float>>(const std::vector<ChunkRequest>&)>;

/// \brief Called after every control step of every episode: (env, episode index, step).
using EpisodeHook = std::function<void(const Env&, std::size_t episode, int step)>;

/// \brief Settings of evaluate_episodes.
struct EvalOptions {
  int replan = 4;                ///< actions executed from each chunk before the policy is asked again
  double ensemble = std::nan("");///< m in [-50, 50]: query at every step and execute the temporal ensemble
                                 ///< of the chunks covering it (TemporalEnsemble, decay m: m > 0 weighs
                                 ///< the newest chunk highest, m < 0 the oldest, as ACT does); NaN: off
  int batch = 16;                ///< episodes in lock-step (1: one after another); no effect on results
  std::uint64_t sampler_seed = 0;///< with the episode's seed, seeds the episode's sampler
  EpisodeHook hook;              ///< optional, e.g. for videos

  void validate() const {
    LVLA_CHECK(replan > 0, "EvalOptions: replan must be > 0, got ", replan);
    LVLA_CHECK(batch > 0, "EvalOptions: batch must be > 0, got ", batch);
    LVLA_CHECK(std::isnan(ensemble) || (std::isfinite(ensemble) && std::abs(ensemble) <= 50.0),
               "EvalOptions: ensemble must be NaN (off) or a decay in [-50, 50] (TemporalEnsemble), got ", ensemble);
  }
};

/// \brief The seed of an episode's sampler: a mix of the evaluation's sampler seed and the
/// episode's environment seed (splitmix64 finaliser), so every episode draws its own stream.
inline std::uint64_t episode_sampler_seed(std::uint64_t sampler_seed, std::uint64_t episode_seed) {
  std::uint64_t z = sampler_seed * 0x9E3779B97F4A7C15ull + episode_seed + 0xD1B54A32D192ED03ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

/// \brief One episode of an evaluation: a task of the simulator and the environment seed.
struct EpisodeSpec {
  std::string task;
  std::uint64_t seed = 0;
};

/// \brief Closed-loop outcome (success or not) of every episode of `episodes`, in order; the
/// episodes may be of different tasks. Up to opt.batch episodes run in lock-step: each round,
/// every unfinished episode asks for a chunk (one call of `policy` for all of them, whatever
/// their tasks) and executes its first opt.replan actions (clamped to [-1, 1]), or with
/// opt.ensemble one ensembled action; a finished episode's slot takes the next episode at once.
/// An episode's result does not depend on opt.batch or on the other episodes when `policy`
/// answers each request as it would alone (VlaPolicy::act_batch does; see policy_chunks).
/// \throws lvla::Error for bad options, an unknown task, or a policy that returns a chunk that is
/// not (rows >= 1, 7).
inline std::vector<bool> evaluate_episodes(const BatchChunkFn& policy, const std::vector<EpisodeSpec>& episodes,
                                           const EnvOptions& env_opt, const EvalOptions& opt) {
  opt.validate();
  LVLA_CHECK(static_cast<bool>(policy), "evaluate_episodes: no policy");
  const bool ensembled = !std::isnan(opt.ensemble);
  std::vector<char> success(episodes.size(), 0);  // not vector<bool>: episodes finish on several threads
  struct Slot {
    std::unique_ptr<Env> env;  // reused by the slot's later episodes of the same task
    std::size_t episode = 0;   // index into `episodes`
    Observation obs;
    std::vector<std::uint8_t> images;
    Rng rng{0};
    TemporalEnsemble<float> te{0.0};
    bool busy = false;
    int step = 0;
  };
  std::vector<Slot> slots(std::min(episodes.size(), static_cast<std::size_t>(opt.batch)));
  std::size_t next = 0;  // the next episode to start
  auto start = [&](Slot& sl) {
    const EpisodeSpec& spec = episodes[next];
    if (!sl.env || sl.env->task().name != spec.task) sl.env = std::make_unique<Env>(spec.task, env_opt);
    sl.episode = next++;
    sl.obs = sl.env->reset(spec.seed);
    sl.rng = Rng(episode_sampler_seed(opt.sampler_seed, spec.seed));
    sl.te = TemporalEnsemble<float>(ensembled ? opt.ensemble : 0.0);
    sl.busy = true;
    sl.step = 0;
  };
  std::vector<ChunkRequest> req;
  std::vector<std::size_t> who;
  for (;;) {
    req.clear();
    who.clear();
    for (std::size_t k = 0; k < slots.size(); ++k) {
      Slot& sl = slots[k];
      if (!sl.busy && next < episodes.size()) start(sl);
      if (!sl.busy) continue;
      sl.images = camera_images(sl.obs);
      ChunkRequest r;
      r.images = sl.images.data();
      r.image_bytes = sl.images.size();
      r.instruction = &sl.env->instruction();
      r.state = sl.obs.state_vector();
      r.rng = &sl.rng;
      r.episode = sl.episode;
      req.push_back(std::move(r));
      who.push_back(k);
    }
    if (req.empty()) break;
    std::vector<Mat<float>> chunks = policy(req);
    LVLA_CHECK(chunks.size() == req.size(), "evaluate_episodes: the policy returned ", chunks.size(),
               " chunks for ", req.size(), " requests");
    for (const Mat<float>& chunk : chunks)
      LVLA_CHECK(chunk.cols() == 7 && chunk.rows() > 0, "evaluate_episodes: the policy returned a (", chunk.rows(),
                 ", ", chunk.cols(), ") chunk, the simulator's actions have 7 entries");
    // The episodes execute their chunks on the threads (set_num_threads), each in its own
    // environment; with a hook (user code, e.g. writing frames) they run on this thread.
    const int threads = opt.hook ? 1 : std::min<int>(num_threads(), static_cast<int>(who.size()));
    std::vector<std::string> errors(who.size());
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(dynamic, 1) if (threads > 1)
#endif
    for (std::size_t q = 0; q < who.size(); ++q) {
      try {
        Slot& sl = slots[who[q]];
        Mat<float>& chunk = chunks[q];
        if (ensembled) {
          sl.te.add(chunk);
          chunk = sl.te.next();  // one action, then query again
        }
        const Index steps = ensembled ? 1 : std::min<Index>(opt.replan, chunk.rows());
        for (Index k = 0; k < steps && sl.busy; ++k) {
          Eigen::Matrix<double, 7, 1> a = chunk.row(k).transpose().cast<double>();
          for (int i = 0; i < 7; ++i) a[i] = std::clamp(a[i], -1.0, 1.0);
          StepResult res = sl.env->step(a);
          if (opt.hook) opt.hook(*sl.env, sl.episode, sl.step);
          ++sl.step;
          sl.obs = std::move(res.obs);
          if (res.done) {
            success[sl.episode] = res.success ? 1 : 0;
            sl.busy = false;
          }
        }
      } catch (const std::exception& e) {
        errors[q] = e.what();
      }
    }
    for (const std::string& e : errors) LVLA_CHECK(e.empty(), "evaluate_episodes: ", e);
  }
  return std::vector<bool>(success.begin(), success.end());
}

/// \brief Closed-loop outcome of one episode per seed of `seeds` on `task` (evaluate_episodes of
/// those EpisodeSpecs).
inline std::vector<bool> evaluate_episodes(const BatchChunkFn& policy, const std::string& task,
                                           const std::vector<std::uint64_t>& seeds, const EnvOptions& env_opt,
                                           const EvalOptions& opt) {
  std::vector<EpisodeSpec> episodes;
  episodes.reserve(seeds.size());
  for (std::uint64_t s : seeds) episodes.push_back({task, s});
  return evaluate_episodes(policy, episodes, env_opt, opt);
}

/// \brief A BatchChunkFn of a policy: one VlaPolicy::act_batch per call, each request with its
/// own sampler. `policy` and `ws` must outlive the function; the workspace is its only state.
/// \throws lvla::Error when a request's images are not the policy's (cameras, image size): build
/// the EnvOptions from the policy's config.
inline BatchChunkFn policy_chunks(const VlaPolicy<float>& policy, PolicyWorkspace<float>& ws) {
  return [&policy, &ws](const std::vector<ChunkRequest>& req) {
    std::vector<PolicySample<float>> obs(req.size());
    std::vector<Rng*> rngs(req.size());
    const PolicyConfig& pc = policy.config();
    const std::size_t image_bytes = static_cast<std::size_t>(pc.cameras * pc.image_size * pc.image_size * 3);
    for (std::size_t i = 0; i < req.size(); ++i) {
      LVLA_CHECK(req[i].images != nullptr && req[i].instruction != nullptr && req[i].rng != nullptr,
                 "policy_chunks: request ", i, " lacks images, instruction or sampler");
      LVLA_CHECK(req[i].image_bytes == image_bytes, "policy_chunks: request ", i, " has ", req[i].image_bytes,
                 " bytes of camera images, the policy reads ", image_bytes, " (", pc.cameras, " camera(s) of ",
                 pc.image_size, " x ", pc.image_size, " x 3): set EnvOptions' image_height, image_width and "
                 "wrist_camera from the policy's config");
      obs[i].images = req[i].images;
      obs[i].text = policy.encode_text(*req[i].instruction);
      obs[i].state = req[i].state;
      rngs[i] = req[i].rng;
    }
    return policy.act_batch(obs, rngs, ws);
  };
}

}  // namespace lvla::eval
