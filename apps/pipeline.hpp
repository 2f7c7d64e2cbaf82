// Glue between the simulator (lvla::sim) and the learning code (lvla::lifelong) for the
// example programs: expert demonstrations -> training samples, closed-loop evaluation, presets.
// The library keeps the two apart (sim never depends on the learning code); the examples wire
// them together here.
#pragma once

#include <algorithm>
#include <chrono>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <unistd.h>

#include "lvla/lvla.hpp"
#include "lvla/eval/closed_loop.hpp"
#include "lvla/sim/sim.hpp"

namespace lvla_pipeline {

using namespace lvla;

/// Sizes of a run: how much data, training and evaluation.
struct Preset {
  std::string name;
  int demos_per_task = 10;      ///< expert demonstrations collected per task
  int steps_per_task = 300;     ///< optimisation steps per task (lifelong methods)
  int joint_steps_factor = 4;   ///< Joint trains this many times longer (the paper: 40k vs 10k)
  /// joint_offline trains once for this many times T x steps_per_task steps (the paper preset:
  /// 2 x 10 x 2000 = 40,000, the paper's Joint steps; a lifelong stream takes 20,000 in all)
  int joint_offline_factor = 2;
  int joint_offline_steps = 0;  ///< joint_offline's steps when > 0 (instead of the factor's)
  int eval_episodes = 5;        ///< closed-loop episodes per task at every evaluation but the last
  /// closed-loop episodes per task at the last evaluation, whose row gives SR: 25 on the small
  /// preset, so one run's SR (10 tasks, 250 episodes) has a standard error of at most 3.2 points
  /// (2.9 at SR 30 %); the earlier rows, which only FOR and ACC_t read, keep eval_episodes
  int final_episodes = 25;
  int batch = 16;               ///< current samples per step (and replay samples per step)
  int replan = 4;               ///< actions executed from each predicted chunk
  /// initial-state spread of the tasks' episodes (demonstrations and evaluation alike)
  sim::LayoutSpread layout = sim::LayoutSpread::Narrow;
  /// how that expert gets behind the drawer handle to open the drawer (sim::DrawerApproach)
  sim::DrawerApproach drawer_approach = sim::DrawerApproach::Gap;
  /// the scenes the tasks are set in (sim::SceneSet: single, or the multi-scene suite)
  sim::SceneSet scenes = sim::SceneSet::Single;
};

/// Makes `dir` the output folder (creating it), or throws lvla::Error saying why it cannot be:
/// empty, an existing file, not creatable or not writable.
inline void prepare_output_dir(const std::string& dir) {
  LVLA_CHECK(!dir.empty(), "--out must not be empty");
  std::error_code ec;
  LVLA_CHECK(!std::filesystem::exists(dir, ec) || std::filesystem::is_directory(dir, ec), "--out '", dir,
             "' is a file, not a folder");
  std::filesystem::create_directories(dir, ec);
  LVLA_CHECK(std::filesystem::is_directory(dir), "cannot create the folder --out '", dir, "'",
             ec ? ": " + ec.message() : std::string());
  LVLA_CHECK(::access(dir.c_str(), W_OK | X_OK) == 0, "the folder --out '", dir, "' is not writable: ",
             std::strerror(errno));
}

inline Preset preset(const std::string& name) {
  Preset p;
  p.name = name;
  if (name == "small") return p;
  if (name == "paper") {
    p.demos_per_task = 50;
    p.steps_per_task = 2000;
    p.eval_episodes = 50;
    p.final_episodes = 50;
    p.batch = 32;
    return p;
  }
  if (name == "tiny") {  // smoke test of the whole pipeline
    p.demos_per_task = 2;
    p.steps_per_task = 5;
    p.eval_episodes = 1;
    p.final_episodes = 1;
    p.batch = 4;
    return p;
  }
  throw Error("preset: unknown preset '" + name + "' (small, paper, tiny)");
}

/// The policy architecture every example uses (PolicyConfig defaults, the simulator's state).
inline PolicyConfig default_policy_config() {
  PolicyConfig c;
  c.state_dim = sim::kStateDim;
  c.action_dim = 7;
  return c;
}

/// Help text of the programs' --drawer-approach option (the values of sim::DrawerApproach).
inline const char* drawer_approach_help() {
  return "how the scripted expert of the demonstrations gets behind the drawer handle to open the drawer: gap "
         "(default; above the gap between handle and front, straight down) or contact (in over the handle at 10 cm "
         "until the drawer front stops the fingers, then down; tolerates 2.5 cm of error in x; sim::DrawerApproach)";
}

/// The environment options of the pipeline for a policy: square camera images of the policy's
/// image_size, the wrist camera when it reads two cameras, the robot state its state_dim stands
/// for (sim::state_layout_for_dim: 16 pose, 2 gripper; it throws for any other), the
/// initial-state spread `layout` and the scripted expert's way of opening the drawer `drawer`
/// (which matters only where demonstrations are collected).
inline sim::EnvOptions env_options(const PolicyConfig& pc, sim::LayoutSpread layout,
                                   sim::DrawerApproach drawer = sim::DrawerApproach::Gap,
                                   sim::SceneSet scenes = sim::SceneSet::Single) {
  sim::EnvOptions opt;
  opt.drawer_approach = drawer;
  opt.scenes = scenes;
  opt.image_height = static_cast<int>(pc.image_size);
  opt.image_width = static_cast<int>(pc.image_size);
  opt.wrist_camera = pc.cameras == 2;
  opt.state_layout = sim::state_layout_for_dim(static_cast<long>(pc.state_dim));
  opt.layout = layout;
  return opt;
}

/// The policy's camera input of an observation: the agentview image, followed by the wrist
/// image when the environment renders one (cameras * H * W * 3 bytes).
inline std::vector<std::uint8_t> observation_images(const sim::Observation& obs) { return eval::camera_images(obs); }

/// \brief The tasks of a --tasks argument: "lifelong" or "pretrain" (a suite, in its order) or a
/// comma-separated list of task names; throws lvla::Error for an empty list or an unknown name.
inline std::vector<std::string> parse_task_list(const std::string& arg) {
  if (arg == "lifelong") return sim::task_names(sim::TaskSuite::Lifelong);
  if (arg == "pretrain") return sim::task_names(sim::TaskSuite::Pretrain);
  std::vector<std::string> tasks;
  std::stringstream ss(arg);
  for (std::string item; std::getline(ss, item, ',');)
    if (!item.empty()) tasks.push_back(item);
  LVLA_CHECK(!tasks.empty(), "--tasks: no task given");
  for (const std::string& t : tasks) sim::find_task(t);  // clear errors before any work
  return tasks;
}

/// The integers of a comma-separated option value such as "0,5,10" (`option` names it in the
/// errors), each at least `min`; throws lvla::Error for anything else or an empty list.
inline std::vector<std::size_t> parse_count_list(const std::string& arg, const char* option, std::size_t min) {
  std::vector<std::size_t> v;
  std::stringstream ss(arg);
  for (std::string item; std::getline(ss, item, ',');) {
    LVLA_CHECK(!item.empty() && item.size() < 10 && item.find_first_not_of("0123456789") == std::string::npos,
               option, ": expected comma-separated integers >= ", min, ", got '", arg, "'");
    v.push_back(static_cast<std::size_t>(std::stoul(item)));
    LVLA_CHECK(v.back() >= min, option, ": values must be >= ", min, ", got ", v.back());
  }
  LVLA_CHECK(!v.empty(), option, ": at least one value");
  return v;
}

/// The first episode seed of the demonstrations that lvla_lifelong collects for stage `t` (the
/// t-th task of the order, from 0) of a stream with seed `seed`, and that lvla_pretrain collects
/// for the k-th pretraining task with --seed `seed`. The other programs use them to reach the
/// same demonstrations.
inline std::uint64_t stream_demo_seed(std::uint64_t seed, std::uint64_t t) { return seed * 1000003 + 10007 * t; }
inline std::uint64_t pretrain_demo_seed(std::uint64_t seed, std::uint64_t k) { return seed * 100000 + 1000 * k; }

/// Vocabulary from every task's instruction and paraphrases (pretraining and lifelong tasks).
inline WordTokenizer task_vocabulary() {
  std::vector<std::string> texts;
  for (const sim::Task& t : sim::all_tasks()) {
    texts.push_back(t.instruction);
    for (const std::string& p : t.paraphrases) texts.push_back(p);
  }
  return WordTokenizer::build(texts);
}

/// The (x, y) table positions (m) of the five objects in sim::Object order, as they are now in
/// `env`: the auxiliary targets of collect_task_data's samples and lvla_position_probe's labels.
inline Eigen::VectorXd object_table_xy(const sim::Env& env) {
  Eigen::VectorXd xy(2 * sim::kNumObjects);
  for (int o = 0; o < sim::kNumObjects; ++o) {
    const sim::Vec3 p = env.scene().object_pos(env.data(), static_cast<sim::Object>(o));
    xy[2 * o] = p.x();
    xy[2 * o + 1] = p.y();
  }
  return xy;
}

/// \brief What every sample's auxiliary target (LifelongSample::aux, the regression of
/// LearnerConfig::aux_weight) holds.
///
/// - Objects (the default): the (x, y) table positions of the five objects (object_table_xy).
/// - ObjectsAndTcp: the same, then the TCP position (x, y, z; m, world frame), as the sample's
///   observation reports it. With a state that leaves the arm's pose out
///   (sim::StateLayout::Gripper), the trained weights must then carry where the arm is, as well
///   as the objects, from the image alone.
/// - Tcp: the TCP position alone.
enum class AuxTargets { Objects, ObjectsAndTcp, Tcp };

/// "objects", "objects_tcp" or "tcp" (lvla_lifelong's --object-loss-targets values).
inline const char* aux_targets_name(AuxTargets a) {
  switch (a) {
    case AuxTargets::ObjectsAndTcp: return "objects_tcp";
    case AuxTargets::Tcp: return "tcp";
    default: return "objects";
  }
}

/// \brief The AuxTargets named `name`: "objects", "objects_tcp" or "tcp".
/// \throws lvla::Error for any other name.
inline AuxTargets aux_targets_from_name(const std::string& name) {
  if (name == "objects") return AuxTargets::Objects;
  if (name == "objects_tcp") return AuxTargets::ObjectsAndTcp;
  if (name == "tcp") return AuxTargets::Tcp;
  throw Error("unknown auxiliary targets '" + name + "' (objects, objects_tcp, tcp)");
}

/// The auxiliary target `which` of the step whose observation is `obs`, in `env` as it is now:
/// 10, 13 or 3 values (AuxTargets).
inline Eigen::VectorXd aux_target(const sim::Env& env, const sim::Observation& obs, AuxTargets which) {
  if (which == AuxTargets::Tcp) return obs.ee_pos;
  const Eigen::VectorXd xy = object_table_xy(env);
  if (which == AuxTargets::Objects) return xy;
  Eigen::VectorXd t(xy.size() + 3);
  t << xy, obs.ee_pos;
  return t;
}

/// One kept demonstration of collect_task_data.
struct DemoEpisode {
  std::uint64_t seed = 0;  ///< the Env::reset seed of the demonstration
  std::size_t first = 0;   ///< index of its first sample in TaskData::samples
  std::size_t length = 0;  ///< its samples (control steps)
};

/// Collects `demos` successful expert episodes of a task (seeds from `seed` upwards) and turns
/// every step into a sample: the camera images (observation_images), the instruction, the state
/// and the chunk of the next H actions (the last action repeated past the end of the episode).
/// `episodes`, when given, receives each kept demonstration's episode seed and sample range.
/// Every sample's `aux` holds the target of the learner's auxiliary loss
/// (LearnerConfig::aux_weight) at its step: `aux` (AuxTargets), by default the (x, y) of the five
/// objects (sim::Object order).
inline TaskData<float> collect_task_data(const std::string& task, int demos, std::uint64_t seed, Index horizon,
                                         const sim::EnvOptions& env_opt, std::int64_t task_id, bool verbose = true,
                                         std::vector<DemoEpisode>* episodes = nullptr,
                                         AuxTargets aux = AuxTargets::Objects) {
  sim::Env env(task, env_opt);
  TaskData<float> data;
  data.task_id = task_id;
  data.name = task;
  int kept = 0, tried = 0;
  const auto t0 = std::chrono::steady_clock::now();
  while (kept < demos) {
    LVLA_CHECK(tried < 3 * demos + 10, "collect_task_data: the expert of '", task, "' failed ", tried - kept,
               " of ", tried, " episodes");
    sim::ScriptedExpert expert;
    const std::uint64_t episode_seed = seed + static_cast<std::uint64_t>(tried);
    sim::Observation obs = env.reset(episode_seed);
    ++tried;
    std::vector<sim::Observation> observations;
    std::vector<Eigen::Matrix<double, 7, 1>> actions;
    std::vector<Eigen::VectorXf> objects;  // the samples' auxiliary targets
    sim::StepResult r;
    do {
      objects.push_back(aux_target(env, obs, aux).cast<float>());
      const Eigen::Matrix<double, 7, 1> a = expert.act(env);
      r = env.step(a);
      observations.push_back(std::move(obs));
      actions.push_back(a);
      obs = std::move(r.obs);
    } while (!r.done);
    if (!r.success) continue;
    ++kept;
    const Index n = static_cast<Index>(actions.size());
    if (episodes) episodes->push_back({episode_seed, data.samples.size(), static_cast<std::size_t>(n)});
    for (Index t = 0; t < n; ++t) {
      LifelongSample<float> s;
      const sim::Observation& o = observations[static_cast<std::size_t>(t)];
      // (the plain copy for one camera: with observation_images alone GCC 12 prints a false
      // -Wnonnull inside std::vector's copy assignment, depending on inlining)
      if (o.wrist_rgb.empty()) s.images = o.agentview_rgb;
      else s.images = observation_images(o);
      s.instruction = env.instruction();
      s.state = o.state_vector();
      s.aux = objects[static_cast<std::size_t>(t)];
      s.actions.resize(horizon, 7);
      for (Index k = 0; k < horizon; ++k)
        s.actions.row(k) = actions[static_cast<std::size_t>(std::min(t + k, n - 1))].cast<float>().transpose();
      data.samples.push_back(std::move(s));
    }
  }
  if (verbose) {
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("  collected %d demos of %s (%zu samples, %.1f s)\n", kept, task.c_str(), data.samples.size(), secs);
    std::fflush(stdout);
  }
  return data;
}

/// Predicts an action chunk (H, 7) from (image, instruction, state), one observation at a time
/// (the diagnostics tools' policies; the apps evaluate with eval::policy_chunks).
using ChunkPolicy = std::function<Mat<float>(const std::uint8_t*, const std::string&, const Vec<float>&)>;

/// Optional per-frame hook (for videos): called with the env after every control step.
using FrameHook = std::function<void(const sim::Env&, int step)>;

/// Closed-loop outcome of one episode per seed in `seeds` with a one-observation policy: the
/// episodes run one after another (eval::evaluate_episodes with batch 1; `policy` draws its noise
/// itself, so the episodes' sampler seeds are unused). A finite `ensemble` m queries the policy
/// at every step and executes the temporal ensemble of the chunks that cover it (decay m);
/// NaN (the default) is off.
inline std::vector<bool> evaluate_episodes(const ChunkPolicy& policy, const std::string& task,
                                           const std::vector<std::uint64_t>& seeds, int replan,
                                           const sim::EnvOptions& env_opt, const FrameHook& hook = {},
                                           double ensemble = std::nan("")) {
  eval::EvalOptions opt;
  opt.replan = replan;
  opt.ensemble = ensemble;
  opt.batch = 1;
  if (hook) opt.hook = [&hook](const sim::Env& env, std::size_t, int step) { hook(env, step); };
  const eval::BatchChunkFn one = [&policy](const std::vector<eval::ChunkRequest>& req) {
    return std::vector<Mat<float>>{policy(req[0].images, *req[0].instruction, req[0].state)};
  };
  return eval::evaluate_episodes(one, task, seeds, env_opt, opt);
}

/// Closed-loop success rates of `policy` on several tasks, all their episodes in one lock-step
/// pool (eval::evaluate_episodes across tasks, so a batch fills even with few episodes per
/// task): task k's `episodes` episodes have seeds seeds[k], seeds[k] + 1, ...; each episode's
/// success, per task in the order of `tasks`. The same outcomes as each task evaluated alone.
inline std::vector<std::vector<bool>> evaluate_task_outcomes(const eval::BatchChunkFn& policy,
                                                            const std::vector<std::string>& tasks, int episodes,
                                                            const std::vector<std::uint64_t>& seeds,
                                                            const sim::EnvOptions& env_opt, const eval::EvalOptions& opt,
                                                            Communicator* comm = nullptr) {
  LVLA_CHECK(episodes > 0, "evaluate_tasks: episodes must be > 0, got ", episodes);
  LVLA_CHECK(seeds.size() == tasks.size(), "evaluate_tasks: ", seeds.size(), " seeds for ", tasks.size(), " tasks");
  std::vector<eval::EpisodeSpec> specs;
  for (std::size_t k = 0; k < tasks.size(); ++k)
    for (int e = 0; e < episodes; ++e) specs.push_back({tasks[k], seeds[k] + static_cast<std::uint64_t>(e)});
  std::vector<bool> ok;
  if (comm != nullptr && comm->size() > 1) {
    // data-parallel: every rank holds the same policy and runs every size-th episode; each
    // episode is seeded on its own, so the outcomes are those of one process running them all
    const std::size_t n = static_cast<std::size_t>(comm->size()), me = static_cast<std::size_t>(comm->rank());
    std::vector<eval::EpisodeSpec> mine;
    for (std::size_t i = me; i < specs.size(); i += n) mine.push_back(specs[i]);
    std::vector<double> won(specs.size(), 0.0);
    if (!mine.empty()) {
      const std::vector<bool> got = eval::evaluate_episodes(policy, mine, env_opt, opt);
      for (std::size_t j = 0; j < got.size(); ++j) won[me + j * n] = got[j] ? 1.0 : 0.0;
    }
    comm->sum(won.data(), won.size());
    for (double w : won) ok.push_back(w > 0.5);
  } else {
    ok = eval::evaluate_episodes(policy, specs, env_opt, opt);
  }
  std::vector<std::vector<bool>> out(tasks.size());
  for (std::size_t k = 0; k < tasks.size(); ++k)
    out[k].assign(ok.begin() + static_cast<std::ptrdiff_t>(k * episodes),
                  ok.begin() + static_cast<std::ptrdiff_t>((k + 1) * episodes));
  return out;
}

/// The success fraction of each task's outcomes.
inline std::vector<double> success_fractions(const std::vector<std::vector<bool>>& outcomes) {
  std::vector<double> sr;
  for (const std::vector<bool>& o : outcomes)
    sr.push_back(static_cast<double>(std::count(o.begin(), o.end(), true)) / static_cast<double>(o.size()));
  return sr;
}

/// Closed-loop success rates of `policy` on each of `tasks`, `episodes` seeded episodes each
/// (task k's seeds from seeds[k] upwards), all in one lock-step pool (eval::evaluate_episodes).
inline std::vector<double> evaluate_tasks(const eval::BatchChunkFn& policy, const std::vector<std::string>& tasks,
                                          int episodes, const std::vector<std::uint64_t>& seeds,
                                          const sim::EnvOptions& env_opt, const eval::EvalOptions& opt,
                                          Communicator* comm = nullptr) {
  return success_fractions(evaluate_task_outcomes(policy, tasks, episodes, seeds, env_opt, opt, comm));
}

/// Closed-loop success rate of `policy` over `episodes` seeded episodes (seeds from `seed`
/// upwards), batched in lock-step (eval::evaluate_episodes; the batch does not change results).
inline double evaluate_task(const eval::BatchChunkFn& policy, const std::string& task, int episodes,
                            std::uint64_t seed, const sim::EnvOptions& env_opt, const eval::EvalOptions& opt,
                            Communicator* comm = nullptr) {
  return evaluate_tasks(policy, {task}, episodes, {seed}, env_opt, opt, comm)[0];
}

/// The training steps of each stage of a stream of T tasks for a method: the preset's steps per
/// task; Joint's joint_steps_factor times as many; joint_offline's one stage joint_offline_steps
/// (or joint_offline_factor x T x the steps per task).
inline int stage_steps(const MethodSpec& spec, const Preset& P, Index T) {
  if (spec.offline)
    return P.joint_offline_steps > 0 ? P.joint_offline_steps : P.steps_per_task * P.joint_offline_factor * static_cast<int>(T);
  return spec.joint ? P.steps_per_task * P.joint_steps_factor : P.steps_per_task;
}

/// The closed-loop evaluations of one lifelong stream (lvla_lifelong's and the Python module's):
/// the first n tasks of the order, task i's episodes seeded from 500000 + 1000 i, so every
/// evaluation of the stream runs the same episodes and the last one's start with the others';
/// all of them in one lock-step pool with one batched act (the batch does not change results),
/// each episode's sampler seeded by the run's seed and its own. lifelong_vla_tied_gate, which
/// trains no gate, is evaluated with the oracle of its roles: alpha 0 on every instruction of
/// the task learned last (the newest of the n), 1 on every older one. With a communicator of
/// several ranks (data-parallel), the episodes are shared among them.
class StreamEvaluator {
 public:
  StreamEvaluator(VlaPolicy<float>& policy, bool tied_gate, std::vector<std::string> order, const Preset& P,
                  const PolicyConfig& pc, int eval_batch, std::uint64_t seed, Communicator* comm = nullptr)
      : order_(std::move(order)), env_(env_options(pc, P.layout, sim::DrawerApproach::Gap, P.scenes)), comm_(comm) {
    const eval::BatchChunkFn policy_act = eval::policy_chunks(policy, ws_);
    act_ = !tied_gate ? policy_act : eval::BatchChunkFn([this, policy_act](const std::vector<eval::ChunkRequest>& req) {
      ws_.adapters.alpha_rows.resize(req.size());
      for (std::size_t i = 0; i < req.size(); ++i) ws_.adapters.alpha_rows[i] = newest_.count(*req[i].instruction) ? 0.0 : 1.0;
      std::vector<Mat<float>> out = policy_act(req);
      ws_.adapters.alpha_rows.clear();
      return out;
    });
    opt_.replan = P.replan;
    opt_.batch = eval_batch;
    opt_.sampler_seed = seed;
  }
  StreamEvaluator(const StreamEvaluator&) = delete;  // act_ points into this object
  StreamEvaluator& operator=(const StreamEvaluator&) = delete;

  /// Each episode's success on the first n tasks of the order, `episodes` each.
  std::vector<std::vector<bool>> seen(Index n, int episodes) {
    std::vector<std::string> tasks;
    std::vector<std::uint64_t> seeds;
    for (Index i = 0; i < n; ++i) {
      tasks.push_back(order_[static_cast<std::size_t>(i)]);
      seeds.push_back(500000 + 1000 * static_cast<std::uint64_t>(i));
    }
    const sim::Task& newest = sim::find_task(order_[static_cast<std::size_t>(n - 1)]);
    newest_.clear();
    for (int v = 0; v <= static_cast<int>(newest.paraphrases.size()); ++v) newest_.insert(newest.instruction_variant(v));
    return evaluate_task_outcomes(act_, tasks, episodes, seeds, env_, opt_, comm_);
  }
  /// The act (and options) of the last seen() call's setting, e.g. for other episodes.
  const eval::BatchChunkFn& act() const { return act_; }
  const eval::EvalOptions& options() const { return opt_; }
  const sim::EnvOptions& env() const { return env_; }

 private:
  std::vector<std::string> order_;
  sim::EnvOptions env_;
  Communicator* comm_;
  PolicyWorkspace<float> ws_;
  std::set<std::string> newest_;
  eval::BatchChunkFn act_;
  eval::EvalOptions opt_;
};

/// Each task's episode outcomes as a string of '1' (success) and '0' (as run records hold them).
inline std::vector<std::string> outcome_strings(const std::vector<std::vector<bool>>& outcomes) {
  std::vector<std::string> out;
  for (const std::vector<bool>& task : outcomes) {
    out.emplace_back();
    for (bool ok : task) out.back() += ok ? '1' : '0';
  }
  return out;
}

/// One training step of run_stage, as its step hook sees it.
struct StageStep {
  int step = 0, steps = 0;  ///< this step (from 1) of the stage's steps
  /// the losses' running averages over the stage (weight 0.05 on the newest step)
  double avg_loss = 0, avg_aux = 0;
  /// the gate's alpha on each row of this step, with whether the row was a replay row
  const std::vector<std::pair<double, bool>>* alphas = nullptr;
  double seconds = 0;  ///< training time of the stage so far
};

/// What one stage of a stream (one task; joint_offline's one stage over all of them) leaves.
struct StageResult {
  /// the gate's mean alpha on the prefix cache's samples of each task seen so far, after the
  /// stage (NaN for a task the cache holds none of); empty unless the method has a gate and a
  /// prefix cache that holds samples (Learner::gate_alpha_by_task)
  std::vector<double> gate_alpha;
  /// the gate's mean alpha over the stage's training steps on current and on replay rows (NaN
  /// where there were none); set only where gate_alpha is (as run.json records them)
  double train_alpha_current = std::nan(""), train_alpha_replay = std::nan("");
  std::vector<std::vector<bool>> outcomes;  ///< each evaluation episode's success, per seen task
  std::vector<double> success;              ///< the seen tasks' success fractions
  double train_seconds = 0, eval_seconds = 0;
  double replay_bytes = 0;  ///< the bytes the replay memory holds of the stage's task
};

/// run_stage's hooks: after every training step, and once training ends (before evaluation,
/// with the gate's figures and the training time filled in).
struct StageHooks {
  std::function<void(const StageStep&)> step;
  std::function<void(const StageResult&)> trained;
};

/// Stage t of a stream of T tasks (lvla_lifelong's and the Python module's): `steps` training
/// steps on task t's demonstrations (joint_offline: t = T - 1 and all T tasks' at once), then the
/// evaluation of the first t + 1 tasks, with the preset's final episodes when t is the last
/// stage. task_data(i) returns task i's demonstrations by reference, held by the caller for the
/// whole stream (the learner keeps what it replays); all a stage needs are fetched (collected)
/// before its training clock starts.
inline StageResult run_stage(PolicyLearner<float>& L, const MethodSpec& spec, Index t, Index T, int steps,
                             const std::function<const TaskData<float>&(Index)>& task_data,
                             StreamEvaluator& evaluator, const Preset& P, const StageHooks& hooks = {}) {
  LVLA_CHECK(t >= 0 && t < T && (!spec.offline || t == T - 1), "run_stage: stage ", t, " of a stream of ", T,
             " tasks", spec.offline ? " (an offline method's one stage is the last)" : "");
  LVLA_CHECK(steps >= 1, "run_stage: steps must be >= 1, got ", steps);
  StageResult r;
  const TaskData<float>& d = task_data(spec.offline ? 0 : t);
  if (spec.offline)
    for (Index i = 1; i < T; ++i) task_data(i);
  const auto t0 = std::chrono::steady_clock::now();
  auto seconds = [](std::chrono::steady_clock::time_point since) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - since).count();
  };
  L.begin_task(d);
  if (spec.offline)
    for (Index i = 1; i < T; ++i) L.restore_seen_task(task_data(i));
  double a_sum[2] = {0, 0};
  long a_n[2] = {0, 0};
  StageStep st;
  st.steps = steps;
  for (int s = 1; s <= steps; ++s) {
    const StepLosses losses = L.train_step();
    st.avg_loss = s == 1 ? losses.total : 0.95 * st.avg_loss + 0.05 * losses.total;
    st.avg_aux = s == 1 ? losses.aux : 0.95 * st.avg_aux + 0.05 * losses.aux;
    const std::vector<std::pair<double, bool>> alphas = L.last_step_alphas();
    for (const auto& ar : alphas) {
      a_sum[ar.second ? 1 : 0] += ar.first;
      ++a_n[ar.second ? 1 : 0];
    }
    if (hooks.step) {
      st.step = s;
      st.alphas = &alphas;
      st.seconds = seconds(t0);
      hooks.step(st);
    }
  }
  L.end_task();
  const std::map<std::int64_t, double> by_task = L.gate_alpha_by_task();
  if (!by_task.empty()) {
    for (Index i = 0; i <= t; ++i) {
      const auto it = by_task.find(static_cast<std::int64_t>(i));
      r.gate_alpha.push_back(it == by_task.end() ? std::nan("") : it->second);
    }
    r.train_alpha_current = a_n[0] ? a_sum[0] / a_n[0] : std::nan("");
    r.train_alpha_replay = a_n[1] ? a_sum[1] / a_n[1] : std::nan("");
  }
  r.train_seconds = seconds(t0);
  if (hooks.trained) hooks.trained(r);
  const auto t1 = std::chrono::steady_clock::now();
  r.outcomes = evaluator.seen(t + 1, t + 1 == T ? P.final_episodes : P.eval_episodes);  // the last row gives SR
  r.success = success_fractions(r.outcomes);
  r.eval_seconds = seconds(t1);
  const std::map<std::int64_t, std::size_t> bytes = L.replay_bytes_by_task();
  const auto it = bytes.find(static_cast<std::int64_t>(t));
  r.replay_bytes = it == bytes.end() ? 0.0 : static_cast<double>(it->second);
  return r;
}

/// Writes `text` to `path` atomically (lvla::write_file_atomic), creating its directory. The
/// temporary file's name holds the process id and a counter, so runs of several seeds into one
/// --out folder (each rewrites the folder's tables when it finishes) never share one.
inline void write_text_atomic(const std::string& path, const std::string& text) {
  const std::filesystem::path p(path);
  if (p.has_parent_path()) std::filesystem::create_directories(p.parent_path());
  write_file_atomic(path, text, "write_text_atomic");
}

/// The default threads per run: OMP_NUM_THREADS when it is set to a positive integer (as every
/// OpenMP program reads it), else the machine's cores divided by the runs trained at once.
inline int default_threads(int runs_at_once) {
  if (const char* env = std::getenv("OMP_NUM_THREADS")) {
    char* end = nullptr;
    const long n = std::strtol(env, &end, 10);
    if (end != env && *end == '\0' && n >= 1 && n <= 256) return static_cast<int>(n);
  }
  const int cores = std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  return std::max(1, cores / std::max(1, runs_at_once));
}

inline std::string format_duration(double seconds) {
  char buf[32];
  const int s = static_cast<int>(seconds + 0.5);
  if (s >= 3600) std::snprintf(buf, sizeof buf, "%dh%02dm", s / 3600, (s / 60) % 60);
  else if (s >= 60) std::snprintf(buf, sizeof buf, "%dm%02ds", s / 60, s % 60);
  else std::snprintf(buf, sizeof buf, "%ds", s);
  return buf;
}

}  // namespace lvla_pipeline
