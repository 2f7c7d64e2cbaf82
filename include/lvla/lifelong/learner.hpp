// The lifelong learners: one interface (begin task, train steps on the current task's data, end
// task, predict) that drives LifelongVLA (paper section 4, eqs. 8-14) and every baseline of its
// Tables 1-3, so an experiment loops over methods without special cases.
//
// A method is data (MethodSpec): which adapter rides on the frozen backbone (none + trainable
// backbone for SFT, single LoRA, dual gated LoRA, per-task experts), which replay (none, raw
// samples, the prefix cache), which distillation (on replay samples as LifelongVLA, on current
// samples as LwF), and the InfoNCE anchor / EWC / joint-data switches. The objective is
//   L = L_new + lambda L_rep + beta L_dist (+ mu L_nce) (+ EWC penalty),
// each term normalised by its own sample count (eqs. 11-14); the teacher is a detached snapshot
// after the previous task evaluated on the same tuples with the same t', eps'. The backbone is
// modified only by SFT; task identity is never an input.
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "lvla/lifelong/task_data.hpp"
#include "lvla/optim/optim.hpp"
#include "lvla/policy/vla_policy.hpp"
#include "lvla/io/replay_io.hpp"
#include "lvla/replay/replay.hpp"

namespace lvla {

enum class ReplayKind { None, Raw, Prefix };
enum class DistillKind { None, OnReplay, OnCurrent };

/// \brief What distinguishes one lifelong method from another.
struct MethodSpec {
  std::string name;
  AdapterKind adapter = AdapterKind::Lora;
  bool train_backbone = false;      ///< SFT: fine-tune every backbone weight
  /// Fine-tune the action expert's weights (state / action projections, action-time MLP,
  /// decoder, output head) at lr_backbone while the prefix encoder stays frozen (and cached);
  /// with adapter None it replaces the adapters by the whole decoder (a capacity check for Joint)
  bool train_decoder = false;
  ReplayKind replay = ReplayKind::None;
  DistillKind distill = DistillKind::None;
  bool info_nce = false;            ///< InfoNCE anchor between student and teacher features on replay
  bool ewc = false;                 ///< online EWC penalty on the trainable parameters
  bool joint = false;               ///< train on the union of all tasks seen so far
  /// Joint, trained once on every task's data and evaluated once at the end (the paper's Joint
  /// upper bound): the learner is joint; an experiment hands it the other tasks through
  /// restore_seen_task after begin_task(first task) and fills only the accuracy matrix's final
  /// row (compute_final_metrics)
  bool offline = false;
  bool new_expert_per_task = false; ///< AtomicVLA-style: freeze old experts, open a new one
};

/// \brief The named methods (the paper's Tables 1-3 and the ablations).
inline std::vector<std::string> method_names() {
  return {"lifelong_vla", "sft",  "lwf_lora", "er",  "info_vla", "atomic_vla",
          "joint",        "ewc",  "lifelong_vla_raw_replay",     "lifelong_vla_single_lora",
          "joint_offline"};
}

inline MethodSpec method_spec(const std::string& name) {
  MethodSpec m;
  m.name = name;
  if (name == "lifelong_vla") {
    m.adapter = AdapterKind::DualLora;
    m.replay = ReplayKind::Prefix;
    m.distill = DistillKind::OnReplay;
  } else if (name == "sft") {
    m.adapter = AdapterKind::None;
    m.train_backbone = true;
  } else if (name == "lwf_lora") {
    m.distill = DistillKind::OnCurrent;
  } else if (name == "er") {
    m.replay = ReplayKind::Raw;
  } else if (name == "info_vla") {
    m.replay = ReplayKind::Raw;
    m.info_nce = true;
  } else if (name == "atomic_vla") {
    m.adapter = AdapterKind::Experts;
    m.replay = ReplayKind::Prefix;
    m.new_expert_per_task = true;
  } else if (name == "joint") {
    m.joint = true;
  } else if (name == "joint_offline") {
    m.joint = true;
    m.offline = true;
  } else if (name == "ewc") {
    m.ewc = true;
  } else if (name == "lifelong_vla_raw_replay") {
    m.adapter = AdapterKind::DualLora;
    m.replay = ReplayKind::Raw;
    m.distill = DistillKind::OnReplay;
  } else if (name == "lifelong_vla_single_lora") {
    m.replay = ReplayKind::Prefix;
    m.distill = DistillKind::OnReplay;
  } else {
    std::string known;
    for (const std::string& n : method_names()) known += (known.empty() ? "" : ", ") + n;
    throw Error(detail::cat("method_spec: unknown method '", name, "' (known: ", known, ")"));
  }
  return m;
}

/// \brief One current sample of a Joint learner: (index into `tasks`, index into that task's
/// samples): a uniformly chosen task, then a uniform sample of it, so every task weighs the same
/// (drawing from the union of the samples instead was worse: docs/experiments/joint-sampling.md).
/// Every task must hold at least one sample.
template <class S>
std::pair<std::size_t, std::size_t> draw_joint_sample(const std::vector<const TaskData<S>*>& tasks, Rng& rng) {
  LVLA_CHECK(!tasks.empty(), "draw_joint_sample: no tasks to draw from");
  const std::size_t t = static_cast<std::size_t>(rng.uniform_int(tasks.size()));
  LVLA_CHECK(!tasks[t]->samples.empty(), "draw_joint_sample: task '", tasks[t]->name, "' has no samples");
  return {t, static_cast<std::size_t>(rng.uniform_int(tasks[t]->samples.size()))};
}

/// \brief Hyper-parameters shared by every method (paper defaults where the paper gives them).
struct LearnerConfig {
  int batch_current = 16;      ///< current-task samples per step
  int batch_replay = 16;       ///< replay samples per step (once the buffer holds any)
  std::size_t memory = 500;    ///< M, reservoir capacity
  std::size_t quota = 50;      ///< c_t, samples cached per task
  double lambda = 1.0;         ///< weight of L_rep
  double beta = 0.1;           ///< weight of L_dist (LifelongVLA) / of LwF's distillation
  double info_nce_weight = 0.1;
  double info_nce_temperature = 0.1;
  double ewc_lambda = 1000.0;  ///< EWC penalty strength
  double ewc_gamma = 0.9;      ///< online EWC decay of the old Fisher
  int ewc_batches = 8;         ///< batches that estimate the Fisher at the end of a task
  double lr_backbone = 1e-4;   ///< SFT
  double lr_lora = 1e-3;       ///< single LoRA / experts
  double lr_short = 1e-3;      ///< eta_sh
  double lr_long = 3e-4;       ///< eta_lg (< eta_sh)
  double lr_gate = 1e-2;       ///< the gate starts at alpha = 0.5 and needs a faster rate to move
  double grad_clip = 1.0;
  /// Weight of an auxiliary regression in the objective (0: off). A linear head on the decoder's
  /// pooled action features (VlaPolicy::pooled_action_features) predicts every current sample's
  /// LifelongSample::aux target (the pipeline's: where the objects are), standardised per task
  /// and entry with that task's own mean and spread; aux_weight times its mean squared error
  /// joins L_new, and its gradient runs through the decoder into the trained weights, so that
  /// they must carry what the target names from the observation. The head trains with them
  /// (AdamW at lr_lora under the same schedule and clipping) and is never used at inference;
  /// replay samples carry no target.
  double aux_weight = 0.0;
  int warmup_steps = 20;
  /// Per-task learning-rate decay (0: off, the rate stays constant after the warm-up). With
  /// lr_decay_steps = T > warmup_steps every task's rate follows LrSchedule::cosine(warmup_steps, T,
  /// lr_floor) over its own steps: linear warm-up, cosine decay to lr_floor times the rate at
  /// step T, lr_floor after. Set T to the steps each task trains for.
  int lr_decay_steps = 0;
  double lr_floor = 0.1;  ///< the decay's final factor, in [0, 1]
  /// Exponential moving average of the trained weights within a task (0: off). After every
  /// step avg = d avg + (1 - d) theta, starting from the weights at begin_task; end_task puts the
  /// average in place of the trained weights, so evaluation, the teacher, the replay cache, EWC's
  /// anchor and the next task all start from it (the optimizer's moments are kept). Typical 0.99.
  double ema_decay = 0;
  /// Warm the average's decay up: the n-th update of a task (from 1) uses min(ema_decay,
  /// (1 + n) / (10 + n)), so the weights at begin_task are forgotten within tens of steps instead
  /// of weighing ema_decay^n (5 % after 300 steps at 0.99). Off by default.
  bool ema_warmup = false;
  CachePrecision cache_precision = CachePrecision::F32;
  std::uint64_t seed = 0;

  void validate() const {
    LVLA_CHECK(batch_current > 0, "LearnerConfig: batch_current must be > 0, got ", batch_current);
    LVLA_CHECK(batch_replay > 0, "LearnerConfig: batch_replay must be > 0, got ", batch_replay);
    LVLA_CHECK(memory > 0, "LearnerConfig: memory (M) must be > 0, got 0");
    LVLA_CHECK(quota > 0, "LearnerConfig: quota (c_t) must be > 0, got 0");
    for (auto kv : std::vector<std::pair<const char*, double>>{{"lambda", lambda}, {"beta", beta},
                                                               {"info_nce_weight", info_nce_weight},
                                                               {"ewc_lambda", ewc_lambda}})
      LVLA_CHECK(kv.second >= 0 && std::isfinite(kv.second), "LearnerConfig: ", kv.first,
                 " must be finite and >= 0, got ", kv.second);
    for (auto kv : std::vector<std::pair<const char*, double>>{{"lr_backbone", lr_backbone}, {"lr_lora", lr_lora},
                                                               {"lr_short", lr_short}, {"lr_long", lr_long},
                                                               {"lr_gate", lr_gate}})
      LVLA_CHECK(kv.second > 0 && std::isfinite(kv.second), "LearnerConfig: ", kv.first,
                 " must be finite and > 0, got ", kv.second);
    LVLA_CHECK(lr_long < lr_short, "LearnerConfig: eta_lg (lr_long = ", lr_long,
               ") must be below eta_sh (lr_short = ", lr_short, ")");
    LVLA_CHECK(ewc_gamma >= 0 && ewc_gamma <= 1, "LearnerConfig: ewc_gamma must be in [0, 1], got ", ewc_gamma);
    LVLA_CHECK(info_nce_temperature > 0, "LearnerConfig: info_nce_temperature must be > 0");
    LVLA_CHECK(grad_clip > 0, "LearnerConfig: grad_clip must be > 0");
    LVLA_CHECK(aux_weight >= 0 && std::isfinite(aux_weight), "LearnerConfig: aux_weight must be >= 0, got ",
               aux_weight);
    LVLA_CHECK(warmup_steps >= 0 && ewc_batches > 0, "LearnerConfig: warmup_steps >= 0 and ewc_batches > 0");
    LVLA_CHECK(lr_decay_steps >= 0, "LearnerConfig: lr_decay_steps must be >= 0, got ", lr_decay_steps);
    LVLA_CHECK(lr_decay_steps == 0 || lr_decay_steps > warmup_steps, "LearnerConfig: lr_decay_steps (",
               lr_decay_steps, ") must be 0 (no decay) or more than warmup_steps (", warmup_steps,
               "); set it to the steps each task trains for");
    LVLA_CHECK(lr_floor >= 0 && lr_floor <= 1, "LearnerConfig: lr_floor must be in [0, 1], got ", lr_floor);
    LVLA_CHECK(ema_decay >= 0 && ema_decay < 1, "LearnerConfig: ema_decay must be in [0, 1) (0 turns the weight ",
               "average off; 0.99 averages over about 100 steps), got ", ema_decay);
    LVLA_CHECK(!ema_warmup || ema_decay > 0, "LearnerConfig: ema_warmup warms up the weight average's decay, which is "
               "off (ema_decay = 0); set ema_decay (e.g. 0.99) or leave ema_warmup false");
  }
};

/// \brief Losses of one training step (each already normalised by its sample count).
struct StepLosses {
  double total = 0, new_task = 0, replay = 0, distill = 0, nce = 0, ewc = 0;
  double aux = 0;  ///< the auxiliary regression's mean squared error (LearnerConfig::aux_weight)
};

/// \brief The interface every lifelong method implements.
template <class S>
class Learner {
 public:
  virtual ~Learner() = default;
  virtual const MethodSpec& method() const = 0;
  /// \brief Starts task t with its training data (which must outlive the task).
  virtual void begin_task(const TaskData<S>& data) = 0;
  /// \brief One optimisation step on the current task (plus replay); returns its losses.
  virtual StepLosses train_step() = 0;
  /// \brief Ends the task: fills the replay cache, snapshots the teacher, updates EWC.
  virtual void end_task() = 0;
  /// \brief An action chunk (H, A) for one observation; never sees the task id.
  virtual Mat<S> predict(const std::uint8_t* images, const std::string& instruction, const Vec<S>& state) = 0;
  /// \brief Trainable scalars (the paper's Table 3 column).
  virtual Index trainable_parameters() const = 0;
  /// \brief Replay payload bytes held per task id.
  virtual std::map<std::int64_t, std::size_t> replay_bytes_by_task() const = 0;
  /// \brief The policy being trained.
  virtual VlaPolicy<S>& policy() = 0;
};

/// \brief The one implementation of Learner, configured by a MethodSpec.
template <class S>
class PolicyLearner final : public Learner<S> {
 public:
  /// \param base      the policy config (its adapter fields are overridden by the method)
  /// \param backbone  a policy checkpoint whose backbone is loaded (empty: keep the random init)
  PolicyLearner(const MethodSpec& method, const PolicyConfig& base, const WordTokenizer& tokenizer,
                const LearnerConfig& cfg, const std::string& backbone = "")
      : method_(method), cfg_(cfg), rng_(cfg.seed), eval_rng_(Rng(cfg.seed).fork(7)),
        prefix_buffer_(cfg.memory), raw_buffer_(cfg.memory) {
    cfg_.validate();
    PolicyConfig pc = policy_config(method, base, cfg);
    policy_ = std::make_unique<VlaPolicy<S>>(pc, tokenizer, cfg.seed);
    if (!backbone.empty()) policy_->load(backbone, true);
    if (method.train_backbone) policy_->set_backbone_trainable(true);
    else if (method.train_decoder) policy_->set_decoder_trainable(true);
    set_rates();
    const bool needs_teacher = method.distill != DistillKind::None || method.info_nce;
    if (needs_teacher) teacher_ = std::make_unique<VlaPolicy<S>>(pc, tokenizer, cfg.seed);
    opt_ = std::make_unique<AdamW<S>>(policy_->params());
    backbone_before_ = policy_->params().group(VlaPolicy<S>::kBackbone).value;
  }

  /// \brief The policy config a method trains (adapter kind and learning rates filled in).
  static PolicyConfig policy_config(const MethodSpec& m, const PolicyConfig& base, const LearnerConfig& cfg) {
    PolicyConfig pc = base;
    pc.adapter.kind = m.adapter;
    pc.adapter.rates.lora = cfg.lr_lora;
    pc.adapter.rates.experts = cfg.lr_lora;
    pc.adapter.rates.short_term = cfg.lr_short;
    pc.adapter.rates.long_term = cfg.lr_long;
    pc.adapter.rates.gate = cfg.lr_gate;
    return pc;
  }

  const MethodSpec& method() const override { return method_; }
  VlaPolicy<S>& policy() override { return *policy_; }
  const LearnerConfig& config() const { return cfg_; }
  int tasks_done() const { return tasks_done_; }

  void begin_task(const TaskData<S>& data) override {
    check_task_data(data, "Learner::begin_task");
    LVLA_CHECK(current_ == nullptr, "Learner::begin_task: end_task() the previous task first");
    const PolicyConfig& pc = policy_->config();
    LVLA_CHECK(!method_.new_expert_per_task || tasks_done_ < pc.adapter.max_experts, "Learner::begin_task: ",
               method_.name, " opens one LoRA expert per task and all ", pc.adapter.max_experts,
               " are in use; set PolicyConfig::adapter.max_experts to at least the number of tasks in the stream");
    if (!method_.joint) aux_of_.clear();  // earlier tasks' data need not outlive them
    check_aux_targets(data);
    current_ = &data;
    if (method_.joint) seen_.push_back(&data);
    if (method_.new_expert_per_task && tasks_done_ > 0) policy_->adapters()->activate_next_expert(policy_->params());
    if (tasks_done_ == 0 && !normalizers_fitted_) fit_normalizers(data);
    encode_task(data);
    if (tasks_done_ == 0 && policy_->gate() && !policy_->gate()->context_normalized())
      fit_gate_context(data);
    if (!method_.joint) {
      for (auto it = prefix_of_.begin(); it != prefix_of_.end();)
        it = it->first == &data ? std::next(it) : prefix_of_.erase(it);
    }
    start_average();
  }

  StepLosses train_step() override {
    LVLA_CHECK(!average_swapped_, "Learner::train_step: the averaged weights are swapped in; call "
               "swap_averaged_weights() again to put the trained ones back first");
    const StepLosses L = compute_gradients();
    clip_grad_norm(policy_->params(), cfg_.grad_clip);
    ++step_in_task_;
    opt_->step(policy_->params(), lr_factor(step_in_task_));
    if (aux_) {
      clip_grad_norm(aux_->store, cfg_.grad_clip);
      aux_->opt->step(aux_->store, lr_factor(step_in_task_));
    }
    update_average();
    return L;
  }

  /// \brief The factor of every group's learning rate at the `step`-th step of a task (from 1):
  /// the linear warm-up, then 1, or LearnerConfig::lr_decay_steps' cosine decay.
  double lr_factor(int step) const {
    LVLA_CHECK(step >= 1, "Learner::lr_factor: steps count from 1, got ", step);
    // LrSchedule counts the updates already taken (from 0); the 1-based step here makes the
    // warm-up's first factor 1 / W rather than 0 and puts the floor on the T-th update
    if (cfg_.lr_decay_steps > 0)
      return LrSchedule::cosine(cfg_.warmup_steps, cfg_.lr_decay_steps, cfg_.lr_floor).factor(step);
    return cfg_.warmup_steps > 0 ? std::min(1.0, static_cast<double>(step) / cfg_.warmup_steps) : 1.0;
  }

  /// \brief The decay of the weight average's `step`-th update in a task (from 1): ema_decay, or
  /// with LearnerConfig::ema_warmup min(ema_decay, (1 + step) / (10 + step)).
  double ema_decay_at(int step) const {
    LVLA_CHECK(step >= 1, "Learner::ema_decay_at: steps count from 1, got ", step);
    if (!cfg_.ema_warmup) return cfg_.ema_decay;
    return std::min(cfg_.ema_decay, (1.0 + step) / (10.0 + step));
  }

  /// \brief Exchanges the trained weights with their moving average (LearnerConfig::ema_decay),
  /// e.g. to evaluate the average in the middle of a task; a second call exchanges them back.
  /// Only during a task (end_task commits the average) and only with ema_decay > 0.
  void swap_averaged_weights() {
    LVLA_CHECK(cfg_.ema_decay > 0, "Learner::swap_averaged_weights: the weight average is off (LearnerConfig::ema_decay = 0)");
    LVLA_CHECK(current_ != nullptr, "Learner::swap_averaged_weights: only during a task (end_task already puts the average in place)");
    auto& groups = policy_->params().groups();
    for (std::size_t g = 0; g < groups.size(); ++g)
      if (average_[g].size())  // contents, not buffers: the layers' views point into the groups' storage
        std::swap_ranges(average_[g].data(), average_[g].data() + average_[g].size(), groups[g].value.data());
    average_swapped_ = !average_swapped_;
  }
  /// \brief True between two swap_averaged_weights() calls.
  bool averaged_weights_swapped() const { return average_swapped_; }

  /// \brief Which terms of the objective compute_gradients() includes (the tests of eq. 4
  /// compare one backward over everything with separate backward passes per term).
  struct Terms {
    bool new_task = true;  ///< L_new
    bool retention = true; ///< lambda L_rep + beta L_dist (+ the InfoNCE anchor)
  };

  /// \brief Draws a mixed batch and fresh diffusion variables, and leaves the gradients of the
  /// selected terms in the parameter store (zeroed first); no optimizer step.
  StepLosses compute_gradients(Terms terms = Terms{}) {
    LVLA_CHECK(current_ != nullptr, "Learner::train_step: call begin_task first");
    const PolicyConfig& pc = policy_->config();
    const Index h = pc.horizon, a = pc.action_dim;
    // current samples (all seen tasks for joint training)
    batch_.clear();
    for (int i = 0; i < cfg_.batch_current; ++i) {
      if (method_.joint) {
        const auto ti = draw_joint_sample(seen_, rng_);
        batch_.push_back(current_policy_sample(*seen_[ti.first], ti.second));
      } else {
        batch_.push_back(current_policy_sample(*current_, static_cast<std::size_t>(rng_.uniform_int(current_->samples.size()))));
      }
    }
    // replay samples
    const bool replay = replay_size() > 0;
    if (replay) {
      const std::vector<std::size_t> slots =
          method_.replay == ReplayKind::Prefix
              ? prefix_buffer_.sample(static_cast<std::size_t>(cfg_.batch_replay), rng_, ReplaySampling::WithReplacement)
              : raw_buffer_.sample(static_cast<std::size_t>(cfg_.batch_replay), rng_, ReplaySampling::WithReplacement);
      decoded_.resize(slots.size());
      for (std::size_t k = 0; k < slots.size(); ++k) batch_.push_back(replay_policy_sample(slots[k], k));
    }
    rng_.shuffle(batch_);  // current and replay samples shuffled in one mini-batch
    const Index b = static_cast<Index>(batch_.size());
    Index n_new = 0, n_rep = 0;
    for (const PolicySample<S>& s : batch_) (s.replay ? n_rep : n_new) += 1;
    // fresh diffusion variables for every sample (t', eps' for replay)
    policy_->scheduler().sample_times(rng_, b, times_);
    eps_.resize(b * h, a);
    rng_.fill_normal(eps_);
    policy_->params().zero_grad();
    policy_->forward(batch_, times_, eps_, v_, target_, ws_);
    // eq. 11-14: separately normalised new / replay terms
    Vec<S> w_new = Vec<S>::Zero(b), w_rep = Vec<S>::Zero(b);
    for (Index i = 0; i < b; ++i) {
      if (batch_[static_cast<std::size_t>(i)].replay) w_rep[i] = S(1) / S(n_rep);
      else w_new[i] = S(1) / S(n_new);
    }
    StepLosses L;
    Mat<S> dv_term;
    L.new_task = static_cast<double>(mse_loss<S>(v_, target_, w_new, nullptr, &dv_));
    if (!terms.new_task) dv_.setZero();
    const S keep = terms.retention ? S(1) : S(0);
    if (n_rep > 0) {
      L.replay = static_cast<double>(mse_loss<S>(v_, target_, w_rep, nullptr, &dv_term));
      dv_ += keep * S(cfg_.lambda) * dv_term;
    }
    Mat<S> d_pooled;
    const bool have_teacher = teacher_ && tasks_done_ > 0;
    if (aux_) aux_->store.zero_grad();
    if (have_teacher && method_.distill != DistillKind::None) {
      const bool on_replay = method_.distill == DistillKind::OnReplay;
      if (!on_replay || n_rep > 0) {
        teacher_->forward(batch_, times_, eps_, v_teacher_, teacher_target_, teacher_ws_);
        const Vec<S>& w = on_replay ? w_rep : w_new;
        L.distill = static_cast<double>(mse_loss<S>(v_, v_teacher_, w, nullptr, &dv_term));
        // LwF's distillation is on current samples: it belongs to the new-task side there
        dv_ += (on_replay ? keep : (terms.new_task ? S(1) : S(0))) * S(cfg_.beta) * dv_term;
      }
    }
    if (have_teacher && method_.info_nce && n_rep > 1) {
      if (method_.distill == DistillKind::None)
        teacher_->forward(batch_, times_, eps_, v_teacher_, teacher_target_, teacher_ws_);
      L.nce = info_nce(d_pooled);
      if (!terms.retention) d_pooled.setZero();
    }
    const double aux_w = aux_ ? cfg_.aux_weight : 0.0;
    if (aux_) L.aux = aux_loss(w_new, terms.new_task ? static_cast<S>(aux_w) : S(0), d_pooled);
    policy_->backward(dv_, ws_, d_pooled.size() ? &d_pooled : nullptr);
    if (method_.ewc && !ewc_fisher_.empty()) L.ewc = ewc_penalty();
    L.total = L.new_task + cfg_.lambda * L.replay + cfg_.beta * L.distill + cfg_.info_nce_weight * L.nce + L.ewc +
              aux_w * L.aux;
    return L;
  }

  /// \brief The auxiliary loss's head (LearnerConfig::aux_weight; its one group "aux_head": the
  /// (targets, width) weight, then the bias), or null before the first task or with the loss off.
  ParamStore<S>* aux_head() { return aux_ ? &aux_->store : nullptr; }

  /// \brief The learner's generator state (tests replay one step with other terms).
  Rng::State rng_state() const { return rng_.state(); }
  void set_rng_state(const Rng::State& st) { rng_.set_state(st); }

  void end_task() override {
    LVLA_CHECK(current_ != nullptr, "Learner::end_task: no task in progress");
    if (cfg_.ema_decay > 0) {  // the average replaces the trained weights from here on
      if (!average_swapped_) swap_averaged_weights();
      average_.clear();
      average_swapped_ = false;
    }
    const TaskData<S>& data = *current_;
    if (method_.replay == ReplayKind::Prefix) {
      prefix_buffer_.add_task(data.samples.size(), cfg_.quota, rng_, [&](std::size_t i) {
        const LifelongSample<S>& s = data.samples[i];
        Decoded fresh;
        auto it = prefix_of_.find(&data);
        if (it == prefix_of_.end())
          policy_->make_prefix_cache(s.images.data(), texts_.at(s.instruction), fresh.h_pre, fresh.valid, fresh.context, ws_);
        const Decoded& d = it == prefix_of_.end() ? fresh : it->second[i];
        return make_prefix_cache_entry<S>(d.h_pre, std::vector<std::uint8_t>(d.valid.begin(), d.valid.end()), s.state,
                                          s.actions, d.context, data.task_id, cfg_.cache_precision);
      });
    } else if (method_.replay == ReplayKind::Raw) {
      const PolicyConfig& pc = policy_->config();
      raw_buffer_.add_task(data.samples.size(), cfg_.quota, rng_, [&](std::size_t i) {
        const LifelongSample<S>& s = data.samples[i];
        std::vector<RgbImage> imgs;
        const std::size_t per = static_cast<std::size_t>(pc.image_size * pc.image_size * 3);
        for (Index k = 0; k < pc.cameras; ++k) {
          RgbImage im = make_rgb_image(pc.image_size, pc.image_size);
          std::copy(s.images.begin() + static_cast<std::ptrdiff_t>(k * per),
                    s.images.begin() + static_cast<std::ptrdiff_t>((k + 1) * per), im.pixels.begin());
          imgs.push_back(std::move(im));
        }
        const TextTokens& t = texts_.at(s.instruction);
        std::vector<std::int32_t> ids(t.ids.begin(), t.ids.end());
        return make_raw_sample_entry<S>(std::move(imgs), std::move(ids), s.state, s.actions, data.task_id);
      });
    }
    if (method_.ewc) update_fisher();
    if (teacher_) teacher_->copy_from(*policy_);
    current_ = nullptr;
    step_in_task_ = 0;
    ++tasks_done_;
  }

  Mat<S> predict(const std::uint8_t* images, const std::string& instruction, const Vec<S>& state) override {
    return policy_->act(images, policy_->encode_text(instruction), state, eval_rng_, eval_ws_);
  }

  Index trainable_parameters() const override {
    // the trained scalars, and AtomicVLA's frozen old experts, which the method keeps as its own
    Index n = policy_->trainable_parameters();
    for (const auto& g : policy_->params().groups())
      if (g.options.frozen && g.name.rfind("experts.", 0) == 0) n += g.size();
    return n;
  }

  std::map<std::int64_t, std::size_t> replay_bytes_by_task() const override {
    if (method_.replay == ReplayKind::Prefix) return prefix_buffer_.bytes_by_task();
    if (method_.replay == ReplayKind::Raw) return raw_buffer_.bytes_by_task();
    return {};
  }

  /// \brief Writes everything needed to continue the stream bit-identically into `dir` (between
  /// tasks): policy, teacher, optimizer, replay buffer, EWC state and the generators. Each file
  /// is written atomically; the small `learner.json` is written last and marks a complete state.
  void save_state(const std::string& dir) const {
    LVLA_CHECK(current_ == nullptr, "Learner::save_state: only between tasks (end_task first)");
    std::filesystem::create_directories(dir);
    policy_->save(dir + "/policy.safetensors");
    if (teacher_) teacher_->save(dir + "/teacher.safetensors");
    opt_->save_state(dir + "/optimizer.safetensors");
    if (method_.replay == ReplayKind::Prefix) save_replay(dir + "/replay.safetensors", prefix_buffer_);
    if (method_.replay == ReplayKind::Raw) save_replay(dir + "/replay.safetensors", raw_buffer_);
    TensorDict ewc;
    for (const auto& kv : ewc_fisher_) {
      ewc.push_back(make_tensor<S>("fisher." + kv.first, {static_cast<std::uint64_t>(kv.second.size())}, kv.second.data()));
      const Vec<S>& a = ewc_anchor_.at(kv.first);
      ewc.push_back(make_tensor<S>("anchor." + kv.first, {static_cast<std::uint64_t>(a.size())}, a.data()));
    }
    safetensors_save(dir + "/ewc.safetensors", ewc);
    if (aux_) {  // the auxiliary head: (targets, width + 1) values of its one group, and its optimizer
      const Vec<S>& v = aux_->store.group("aux_head").value;
      safetensors_save(dir + "/aux_head.safetensors",
                       TensorDict{make_tensor<S>("aux_head", {static_cast<std::uint64_t>(aux_->w.rows()),
                                                              static_cast<std::uint64_t>(aux_->w.cols() + 1)}, v.data())});
      aux_->opt->save_state(dir + "/aux_optimizer.safetensors");
    }
    nlohmann::json j;
    j["method"] = method_.name;
    j["tasks_done"] = tasks_done_;
    j["normalizers_fitted"] = normalizers_fitted_;
    j["rng"] = rng_json(rng_.state());
    j["eval_rng"] = rng_json(eval_rng_.state());
    const std::string tmp = dir + "/learner.json.tmp";
    {
      std::ofstream f(tmp, std::ios::trunc);
      f << j.dump(2);
      LVLA_CHECK(f.good(), "Learner::save_state: cannot write ", tmp);
    }
    std::filesystem::rename(tmp, dir + "/learner.json");
  }

  /// \brief Restores a state written by save_state into a learner built with the same method,
  /// policy config and learner config. The data of already finished tasks is not needed again
  /// (except by Joint, which must be handed every seen task again through restore_seen_task).
  void load_state(const std::string& dir) {
    LVLA_CHECK(current_ == nullptr && tasks_done_ == 0, "Learner::load_state: load into a fresh learner");
    std::ifstream f(dir + "/learner.json");
    LVLA_CHECK(f.good(), "Learner::load_state: no complete learner state in '", dir, "' (learner.json missing)");
    nlohmann::json j;
    try {
      f >> j;
    } catch (const std::exception& e) {
      throw Error(detail::cat("Learner::load_state: ", dir, "/learner.json is not valid JSON: ", e.what()));
    }
    LVLA_CHECK(j.value("method", std::string()) == method_.name, "Learner::load_state: '", dir, "' holds method '",
               j.value("method", std::string()), "', this learner is '", method_.name, "'");
    const int done = j.at("tasks_done").get<int>();
    if (method_.new_expert_per_task)
      for (int t = 1; t < done; ++t) policy_->adapters()->activate_next_expert(policy_->params());
    policy_->load(dir + "/policy.safetensors");
    if (teacher_) teacher_->load(dir + "/teacher.safetensors");
    opt_->load_state(dir + "/optimizer.safetensors");
    if (method_.replay == ReplayKind::Prefix) prefix_buffer_ = load_prefix_cache<S>(dir + "/replay.safetensors");
    if (method_.replay == ReplayKind::Raw) raw_buffer_ = load_raw_replay<S>(dir + "/replay.safetensors");
    const SafetensorsContents e = safetensors_load(dir + "/ewc.safetensors");
    for (const NamedTensor& t : e.tensors) {
      const std::vector<S> v = tensor_values<S>(t);
      Vec<S> x = Eigen::Map<const Vec<S>>(v.data(), static_cast<Index>(v.size()));
      if (t.name.rfind("fisher.", 0) == 0) ewc_fisher_[t.name.substr(7)] = x;
      else if (t.name.rfind("anchor.", 0) == 0) ewc_anchor_[t.name.substr(7)] = x;
    }
    const bool has_aux = std::filesystem::exists(dir + "/aux_head.safetensors");
    LVLA_CHECK(has_aux == (cfg_.aux_weight > 0) || (!has_aux && j.at("tasks_done").get<int>() == 0),
               "Learner::load_state: '", dir, "' was ", has_aux ? "" : "not ", "trained with an auxiliary loss, this "
               "learner has aux_weight = ", cfg_.aux_weight, "; build it with the settings of that run");
    if (has_aux) {
      const SafetensorsContents h = safetensors_load(dir + "/aux_head.safetensors");
      const Index c = policy_->config().width;
      LVLA_CHECK(h.tensors.size() == 1 && h.tensors[0].shape.size() == 2 && h.tensors[0].shape[0] > 0 &&
                     h.tensors[0].shape[1] == static_cast<std::uint64_t>(c + 1),
                 "Learner::load_state: ", dir, "/aux_head.safetensors is not an auxiliary head of width ", c);
      const std::vector<S> v = tensor_values<S>(h.tensors[0]);
      aux_ = std::make_unique<AuxHead>(static_cast<Index>(h.tensors[0].shape[0]), c, cfg_.lr_lora);
      aux_->store.group("aux_head").value = Eigen::Map<const Vec<S>>(v.data(), static_cast<Index>(v.size()));
      aux_->opt->load_state(dir + "/aux_optimizer.safetensors");
    }
    rng_.set_state(rng_from_json(j.at("rng")));
    eval_rng_.set_state(rng_from_json(j.at("eval_rng")));
    normalizers_fitted_ = j.at("normalizers_fitted").get<bool>();
    tasks_done_ = done;
  }

  /// \brief Adds a task's data to a Joint learner's training set: a finished task's data handed
  /// back to a resumed learner, or, during the first task of an offline Joint run, every other
  /// task of the stream. Each training step draws its samples from the set (draw_joint_sample).
  /// Other methods ignore it.
  void restore_seen_task(const TaskData<S>& data) {
    if (!method_.joint) return;
    check_task_data(data, "Learner::restore_seen_task");
    check_aux_targets(data);
    seen_.push_back(&data);
    encode_task(data);
  }

  /// \brief True when the frozen backbone's values are bit-identical to those after loading.
  bool backbone_unchanged() const {
    return policy_->params().group(VlaPolicy<S>::kBackbone).value == backbone_before_;
  }

  /// \brief Mean gate alpha per sample of the last training step (dual LoRA only), with the
  /// replay mask of that step: the gate's view of current vs replay contexts.
  std::vector<std::pair<double, bool>> last_step_alphas() {
    std::vector<std::pair<double, bool>> out;
    AdapterSet<S>* ad = policy_->adapters();
    if (!ad || !ad->gate()) return out;
    const Mat<S>& alpha = ad->gate()->alpha();
    for (Index i = 0; i < alpha.rows() && i < static_cast<Index>(batch_.size()); ++i)
      out.emplace_back(static_cast<double>(alpha.row(i).mean()), batch_[static_cast<std::size_t>(i)].replay);
    return out;
  }

  /// \brief Mean gate alpha (over layers and cached samples) per task id, on the frozen
  /// contexts held in the prefix cache (dual LoRA with cached-prefix replay; empty otherwise).
  /// The gate's routing of every task it remembers: a task-aware gate gives the task just
  /// learned a low alpha (short-term pathway) and the older ones a high one.
  std::map<std::int64_t, double> gate_alpha_by_task() {
    std::map<std::int64_t, double> out;
    AdapterSet<S>* ad = policy_->adapters();
    if (!ad || !ad->gate() || method_.replay != ReplayKind::Prefix || prefix_buffer_.size() == 0) return out;
    const Index n = static_cast<Index>(prefix_buffer_.size());
    Mat<S> c(n, ad->gate()->config().context_dim);
    for (Index i = 0; i < n; ++i) c.row(i) = prefix_buffer_[static_cast<std::size_t>(i)].context.transpose();
    ad->gate()->forward(c);
    std::map<std::int64_t, std::size_t> count;
    for (Index i = 0; i < n; ++i) {
      const std::int64_t t = prefix_buffer_[static_cast<std::size_t>(i)].task_id;
      out[t] += static_cast<double>(ad->gate()->alpha().row(i).mean());
      ++count[t];
    }
    for (auto& kv : out) kv.second /= static_cast<double>(count[kv.first]);
    return out;
  }

  /// \brief Mean gate alpha for one observation's frozen context (dual LoRA only).
  double gate_alpha(const std::uint8_t* images, const std::string& instruction) {
    AdapterSet<S>* ad = policy_->adapters();
    LVLA_CHECK(ad && ad->gate(), "Learner::gate_alpha: the method has no gate");
    Mat<S> h;
    std::vector<unsigned char> valid;
    Vec<S> ctx;
    policy_->make_prefix_cache(images, policy_->encode_text(instruction), h, valid, ctx, eval_ws_);
    Mat<S> c = ctx.transpose();
    ad->gate()->forward(c);
    return static_cast<double>(ad->gate()->alpha().row(0).mean());
  }

 private:
  void set_rates() {
    ParamStore<S>& st = policy_->params();
    ParamGroupOptions o = st.group(VlaPolicy<S>::kBackbone).options;
    o.lr = cfg_.lr_backbone;
    st.add_group(VlaPolicy<S>::kBackbone, o);
  }

  // The weight average (LearnerConfig::ema_decay) over the groups trained in this task.
  void start_average() {
    average_.clear();
    average_swapped_ = false;
    if (cfg_.ema_decay <= 0) return;
    for (const auto& g : policy_->params().groups()) average_.push_back(g.options.frozen ? Vec<S>() : g.value);
  }
  void update_average() {
    if (cfg_.ema_decay <= 0) return;
    const auto& groups = policy_->params().groups();
    LVLA_CHECK(average_.size() == groups.size(), "Learner: the parameter groups changed during a task");
    const S d = static_cast<S>(ema_decay_at(step_in_task_));
    for (std::size_t g = 0; g < groups.size(); ++g)
      if (average_[g].size()) average_[g] = d * average_[g] + (S(1) - d) * groups[g].value;
  }

  // Encodes a task's instructions once, and with a frozen, un-adapted prefix encoder (h_pre a
  // fixed function of the observation) every sample's prefix once instead of at every step
  // (exactly the same numbers). Already encoded texts and tasks are skipped.
  void encode_task(const TaskData<S>& data) {
    for (const LifelongSample<S>& s : data.samples)
      if (!texts_.count(s.instruction)) texts_[s.instruction] = policy_->encode_text(s.instruction);
    if (!prefix_is_frozen() || prefix_of_.count(&data)) return;
    std::vector<Decoded>& enc = prefix_of_[&data];
    enc.resize(data.samples.size());
    for (std::size_t i = 0; i < data.samples.size(); ++i) {
      const LifelongSample<S>& s = data.samples[i];
      policy_->make_prefix_cache(s.images.data(), texts_.at(s.instruction), enc[i].h_pre, enc[i].valid,
                                 enc[i].context, ws_);
    }
  }

  void fit_normalizers(const TaskData<S>& data) {
    // statistics of the first task's data (a deployment knows its robot's ranges up front; the
    // later tasks reuse them so that cached actions keep their meaning)
    const PolicyConfig& pc = policy_->config();
    const Index n = static_cast<Index>(data.samples.size());
    Mat<S> st(n, pc.state_dim), ac(n * pc.horizon, pc.action_dim);
    for (Index i = 0; i < n; ++i) {
      st.row(i) = data.samples[static_cast<std::size_t>(i)].state.transpose();
      ac.middleRows(i * pc.horizon, pc.horizon) = data.samples[static_cast<std::size_t>(i)].actions;
    }
    if (policy_->action_normalizer().kind() == NormalizationKind::None &&
        policy_->state_normalizer().kind() == NormalizationKind::None &&
        pc.action_normalization != NormalizationKind::None) {
      policy_->fit_normalizers(st, ac);
    }
    if (teacher_) {
      teacher_->state_normalizer() = policy_->state_normalizer();
      teacher_->action_normalizer() = policy_->action_normalizer();
    }
    normalizers_fitted_ = true;
  }

  // The gate's context standardisation from the first task's frozen contexts (teacher alike).
  void fit_gate_context(const TaskData<S>& data) {
    const Index n = static_cast<Index>(data.samples.size());
    Mat<S> c(n, policy_->gate()->config().context_dim);
    const auto it = prefix_of_.find(&data);
    for (Index i = 0; i < n; ++i) {
      if (it != prefix_of_.end()) {
        c.row(i) = it->second[static_cast<std::size_t>(i)].context.transpose();
      } else {
        const LifelongSample<S>& s = data.samples[static_cast<std::size_t>(i)];
        Mat<S> h;
        std::vector<unsigned char> valid;
        Vec<S> ctx;
        policy_->make_prefix_cache(s.images.data(), texts_.at(s.instruction), h, valid, ctx, ws_);
        c.row(i) = ctx.transpose();
      }
    }
    policy_->gate()->fit_context_normalization(c);
    if (teacher_ && teacher_->gate())
      teacher_->gate()->set_context_normalization(policy_->gate()->context_center(), policy_->gate()->context_spread());
  }

  static nlohmann::json rng_json(const Rng::State& st) {
    nlohmann::json j;
    for (int i = 0; i < 4; ++i) j["s"].push_back(std::to_string(st.s[i]));
    j["has_spare"] = st.has_spare;
    std::uint64_t bits;
    std::memcpy(&bits, &st.spare, sizeof bits);
    j["spare_bits"] = std::to_string(bits);
    return j;
  }
  static Rng::State rng_from_json(const nlohmann::json& j) {
    Rng::State st{};
    try {
      for (int i = 0; i < 4; ++i) st.s[i] = std::stoull(j.at("s").at(static_cast<std::size_t>(i)).get<std::string>());
      st.has_spare = j.at("has_spare").get<bool>();
      const std::uint64_t bits = std::stoull(j.at("spare_bits").get<std::string>());
      std::memcpy(&st.spare, &bits, sizeof bits);
    } catch (const std::exception& e) {
      throw Error(detail::cat("Learner::load_state: bad generator state: ", e.what()));
    }
    return st;
  }

  bool prefix_is_frozen() const { return !method_.train_backbone && !policy_->config().adapt_prefix; }

  // A current-task sample: its precomputed prefix when the prefix encoder is frozen, else raw.
  PolicySample<S> current_policy_sample(const TaskData<S>& task, std::size_t idx) const {
    auto it = prefix_of_.find(&task);
    PolicySample<S> p;
    if (it == prefix_of_.end()) {
      p = raw_policy_sample(task.samples[idx], false);
    } else {
      const LifelongSample<S>& s = task.samples[idx];
      const Decoded& d = it->second[idx];
      p.h_pre = &d.h_pre;
      p.prefix_valid = &d.valid;
      p.context = &d.context;
      p.state = s.state;
      p.actions = s.actions;
    }
    p.aux = aux_target(task, idx);
    return p;
  }

  PolicySample<S> raw_policy_sample(const LifelongSample<S>& s, bool replay) const {
    PolicySample<S> p;
    p.images = s.images.data();
    p.text = texts_.at(s.instruction);
    p.state = s.state;
    p.actions = s.actions;
    p.replay = replay;
    return p;
  }

  PolicySample<S> replay_policy_sample(std::size_t slot, std::size_t k) {
    PolicySample<S> p;
    p.replay = true;
    Decoded& d = decoded_[k];
    if (method_.replay == ReplayKind::Prefix) {
      const PrefixCacheEntry<S>& e = prefix_buffer_[slot];
      e.decode_h_pre(d.h_pre);
      d.valid.assign(e.prefix_mask.begin(), e.prefix_mask.end());
      d.context = e.context;
      p.h_pre = &d.h_pre;
      p.prefix_valid = &d.valid;
      p.context = &d.context;
      p.state = e.state;
      p.actions = e.actions;
    } else {
      const RawSampleEntry<S>& e = raw_buffer_[slot];
      d.images.clear();
      for (const RgbImage& im : e.images) d.images.insert(d.images.end(), im.pixels.begin(), im.pixels.end());
      p.images = d.images.data();
      p.text.ids.assign(e.instruction_ids.begin(), e.instruction_ids.end());
      p.text.valid.resize(p.text.ids.size());
      for (std::size_t i = 0; i < p.text.ids.size(); ++i) p.text.valid[i] = p.text.ids[i] != WordTokenizer::kPad;
      p.state = e.state;
      p.actions = e.actions;
    }
    return p;
  }

  std::size_t replay_size() const {
    if (method_.replay == ReplayKind::Prefix) return prefix_buffer_.size();
    if (method_.replay == ReplayKind::Raw) return raw_buffer_.size();
    return 0;
  }

  // InfoNCE between student and teacher pooled action features on replay rows: positives are
  // the same sample's teacher features, negatives the other replay samples' (cosine
  // similarity / temperature). Fills d_pooled (B, C) with mu * dL/d(student features).
  double info_nce(Mat<S>& d_pooled) {
    Mat<S> fs, ft;
    policy_->pooled_action_features(ws_, fs);
    teacher_->pooled_action_features(teacher_ws_, ft);
    std::vector<Index> rows;
    for (Index i = 0; i < static_cast<Index>(batch_.size()); ++i)
      if (batch_[static_cast<std::size_t>(i)].replay) rows.push_back(i);
    const Index n = static_cast<Index>(rows.size()), c = fs.cols();
    d_pooled = Mat<S>::Zero(fs.rows(), c);
    const double tau = cfg_.info_nce_temperature;
    std::vector<Vec<S>> zs(static_cast<std::size_t>(n)), zt(static_cast<std::size_t>(n));
    std::vector<S> ns(static_cast<std::size_t>(n));
    for (Index k = 0; k < n; ++k) {
      const Vec<S> s = fs.row(rows[static_cast<std::size_t>(k)]).transpose();
      const Vec<S> t = ft.row(rows[static_cast<std::size_t>(k)]).transpose();
      ns[static_cast<std::size_t>(k)] = std::max(s.norm(), S(1e-8));
      zs[static_cast<std::size_t>(k)] = s / ns[static_cast<std::size_t>(k)];
      zt[static_cast<std::size_t>(k)] = t / std::max(t.norm(), S(1e-8));
    }
    double loss = 0;
    for (Index k = 0; k < n; ++k) {
      std::vector<double> logits(static_cast<std::size_t>(n));
      double mx = -1e300;
      for (Index j = 0; j < n; ++j) {
        logits[static_cast<std::size_t>(j)] = static_cast<double>(zs[static_cast<std::size_t>(k)].dot(zt[static_cast<std::size_t>(j)])) / tau;
        mx = std::max(mx, logits[static_cast<std::size_t>(j)]);
      }
      double sum = 0;
      for (double& l : logits) sum += std::exp(l - mx);
      loss += -(logits[static_cast<std::size_t>(k)] - mx - std::log(sum)) / static_cast<double>(n);
      // d loss_k / d zs_k = (sum_j p_j zt_j - zt_k) / tau / n
      Vec<S> dz = Vec<S>::Zero(c);
      for (Index j = 0; j < n; ++j) {
        const double pj = std::exp(logits[static_cast<std::size_t>(j)] - mx) / sum;
        dz += static_cast<S>(pj) * zt[static_cast<std::size_t>(j)];
      }
      dz = (dz - zt[static_cast<std::size_t>(k)]) / static_cast<S>(tau * static_cast<double>(n));
      // through the normalisation z = s / |s|
      const Vec<S>& z = zs[static_cast<std::size_t>(k)];
      const Vec<S> ds = (dz - z * z.dot(dz)) / ns[static_cast<std::size_t>(k)];
      d_pooled.row(rows[static_cast<std::size_t>(k)]) = S(cfg_.info_nce_weight) * ds.transpose();
    }
    return loss;
  }

  // Online EWC: F = gamma F_old + F_task (squared gradients of the task loss averaged over
  // batches), anchor theta* = the parameters at the end of the task.
  void update_fisher() {
    ParamStore<S>& st = policy_->params();
    std::map<std::string, Vec<S>> fisher;
    for (const auto& g : st.groups())
      if (!g.options.frozen) fisher[g.name] = Vec<S>::Zero(g.size());
    const PolicyConfig& pc = policy_->config();
    for (int k = 0; k < cfg_.ewc_batches; ++k) {
      std::vector<PolicySample<S>> b;
      for (int i = 0; i < cfg_.batch_current; ++i)
        b.push_back(raw_policy_sample(current_->samples[rng_.uniform_int(current_->samples.size())], false));
      st.zero_grad();
      Vec<S> w = Vec<S>::Constant(static_cast<Index>(b.size()), S(1) / S(b.size()));
      policy_->train_step(b, w, rng_, ws_);
      for (auto& kv : fisher) kv.second += st.group(kv.first).grad.array().square().matrix() / S(cfg_.ewc_batches);
    }
    (void)pc;
    for (auto& kv : fisher) {
      auto it = ewc_fisher_.find(kv.first);
      if (it == ewc_fisher_.end()) ewc_fisher_[kv.first] = kv.second;
      else it->second = S(cfg_.ewc_gamma) * it->second + kv.second;
      ewc_anchor_[kv.first] = st.group(kv.first).value;
    }
    st.zero_grad();
  }

  // Adds lambda F (theta - theta*) to the gradients; returns lambda/2 sum F (theta - theta*)^2.
  double ewc_penalty() {
    ParamStore<S>& st = policy_->params();
    double pen = 0;
    for (const auto& kv : ewc_fisher_) {
      auto& g = st.group(kv.first);
      if (g.options.frozen) continue;
      const Vec<S> diff = g.value - ewc_anchor_.at(kv.first);
      pen += 0.5 * cfg_.ewc_lambda * static_cast<double>((kv.second.array() * diff.array().square()).sum());
      g.grad += S(cfg_.ewc_lambda) * (kv.second.array() * diff.array()).matrix();
    }
    return pen;
  }

  // The auxiliary regression (LearnerConfig::aux_weight): a linear head (targets, width) and its
  // own optimizer, zero at the start, so the first steps train the head alone.
  struct AuxHead {
    ParamStore<S> store;
    MatMap<S> w{nullptr, 0, 0}, dw{nullptr, 0, 0};
    VecMap<S> b{nullptr, 0}, db{nullptr, 0};
    std::unique_ptr<AdamW<S>> opt;
    AuxHead(Index targets, Index features, double lr) {
      ParamGroupOptions o;
      o.lr = lr;
      store.add_group("aux_head", o);
      store.add("aux_head", "aux_head.weight", targets, features, &w, &dw);
      store.add("aux_head", "aux_head.bias", targets, &b, &db);
      store.finalize();
      opt = std::make_unique<AdamW<S>>(store);
    }
  };

  // With the auxiliary loss on: every sample of `data` must carry a target of one size (the
  // head's, once it exists); builds the head on the first task and standardises the task's
  // targets with its own per-entry mean and spread (spreads below 1e-6 count as 1). Its callers
  // have run check_task_data first, so `data` holds samples.
  void check_aux_targets(const TaskData<S>& data) {
    if (cfg_.aux_weight <= 0 || aux_of_.count(&data)) return;
    const Index p = aux_ ? aux_->w.rows() : static_cast<Index>(data.samples.front().aux.size());
    LVLA_CHECK(p > 0, "Learner: aux_weight = ", cfg_.aux_weight, " needs an auxiliary target in every sample "
               "(LifelongSample::aux), and the samples of '", data.name, "' have none; set aux_weight to 0 or fill the targets");
    Vec<S> mean = Vec<S>::Zero(p), sq = Vec<S>::Zero(p);
    for (const LifelongSample<S>& s : data.samples) {
      LVLA_CHECK(s.aux.size() == p, "Learner: a sample of '", data.name, "' has an auxiliary target of ", s.aux.size(),
                 " entries, expected ", p, " (every sample of every task must have the same)");
      LVLA_CHECK(s.aux.allFinite(), "Learner: a sample of '", data.name, "' has a non-finite auxiliary target");
      mean += s.aux;
    }
    const S n = static_cast<S>(data.samples.size());
    mean /= n;
    for (const LifelongSample<S>& s : data.samples) sq += (s.aux - mean).array().square().matrix();
    Vec<S> scale = (sq / n).array().sqrt().matrix();
    for (Index j = 0; j < p; ++j)
      if (!(scale[j] > S(1e-6))) scale[j] = S(1);
    std::vector<Vec<S>>& out = aux_of_[&data];
    out.reserve(data.samples.size());
    for (const LifelongSample<S>& s : data.samples) out.push_back(((s.aux - mean).array() / scale.array()).matrix());
    if (!aux_) aux_ = std::make_unique<AuxHead>(p, policy_->config().width, cfg_.lr_lora);
  }

  const Vec<S>* aux_target(const TaskData<S>& task, std::size_t idx) const {
    auto it = aux_of_.find(&task);
    return it == aux_of_.end() ? nullptr : &it->second[idx];
  }

  // A task's data must hold samples of the policy's shapes: every entry point that takes a
  // task's data (begin_task, restore_seen_task) refuses anything else before it is stored.
  void check_task_data(const TaskData<S>& data, const char* who) const {
    LVLA_CHECK(!data.samples.empty(), who, ": task '", data.name, "' has no samples");
    const PolicyConfig& pc = policy_->config();
    for (const LifelongSample<S>& s : data.samples) {
      LVLA_CHECK(static_cast<Index>(s.images.size()) == pc.cameras * pc.image_size * pc.image_size * 3, who,
                 ": a sample of '", data.name, "' has ", s.images.size(), " image bytes, the policy expects ",
                 pc.cameras * pc.image_size * pc.image_size * 3);
      LVLA_CHECK(s.state.size() == pc.state_dim && s.actions.rows() == pc.horizon && s.actions.cols() == pc.action_dim,
                 who, ": a sample of '", data.name, "' has state ", s.state.size(), " and actions (", s.actions.rows(),
                 ", ", s.actions.cols(), "), the policy expects ", pc.state_dim, " and (", pc.horizon, ", ",
                 pc.action_dim, ")");
    }
  }

  // Mean over the current samples (weights w_new) of the head's squared error per entry; adds
  // k (this step's weight, 0 where the new-task term is masked out) times its gradient to
  // d_pooled (the pooled action features') and to the head.
  double aux_loss(const Vec<S>& w_new, S k, Mat<S>& d_pooled) {
    Mat<S> f;
    policy_->pooled_action_features(ws_, f);
    const Index b = f.rows(), p = aux_->w.rows();
    if (d_pooled.size() == 0) d_pooled = Mat<S>::Zero(b, f.cols());
    double loss = 0;
    for (Index i = 0; i < b; ++i) {
      const Vec<S>* y = batch_[static_cast<std::size_t>(i)].aux;
      if (!y || w_new[i] == S(0)) continue;
      const Vec<S> r = aux_->w * f.row(i).transpose() + aux_->b - *y;
      loss += static_cast<double>(w_new[i] * r.squaredNorm() / S(p));
      const Vec<S> g = (k * S(2) * w_new[i] / S(p)) * r;  // d(aux_weight L_aux) / d prediction
      d_pooled.row(i) += (aux_->w.transpose() * g).transpose();
      aux_->dw.noalias() += g * f.row(i);
      aux_->db += g;
    }
    return loss;
  }

  struct Decoded {
    Mat<S> h_pre;
    std::vector<unsigned char> valid;
    Vec<S> context;
    std::vector<std::uint8_t> images;
  };

  MethodSpec method_;
  LearnerConfig cfg_;
  Rng rng_, eval_rng_;
  std::unique_ptr<VlaPolicy<S>> policy_, teacher_;
  std::unique_ptr<AdamW<S>> opt_;
  PolicyWorkspace<S> ws_, teacher_ws_, eval_ws_;
  ReservoirBuffer<PrefixCacheEntry<S>> prefix_buffer_;
  ReservoirBuffer<RawSampleEntry<S>> raw_buffer_;
  const TaskData<S>* current_ = nullptr;
  std::vector<const TaskData<S>*> seen_;
  std::map<const TaskData<S>*, std::vector<Decoded>> prefix_of_;  // frozen prefixes of training data
  std::map<const TaskData<S>*, std::vector<Vec<S>>> aux_of_;      // standardised auxiliary targets
  std::unique_ptr<AuxHead> aux_;
  std::map<std::string, TextTokens> texts_;
  std::vector<PolicySample<S>> batch_;
  std::vector<Decoded> decoded_;
  std::vector<double> times_;
  Mat<S> eps_, v_, target_, dv_, v_teacher_, teacher_target_;
  std::map<std::string, Vec<S>> ewc_fisher_, ewc_anchor_;
  std::vector<Vec<S>> average_;  // per parameter group; empty for frozen groups or with the average off
  bool average_swapped_ = false;
  Vec<S> backbone_before_;
  int tasks_done_ = 0;
  int step_in_task_ = 0;
  bool normalizers_fitted_ = false;
};

/// \brief A learner for a named method.
template <class S>
std::unique_ptr<PolicyLearner<S>> make_learner(const std::string& method, const PolicyConfig& policy,
                                               const WordTokenizer& tokenizer, const LearnerConfig& cfg,
                                               const std::string& backbone = "") {
  return std::make_unique<PolicyLearner<S>>(method_spec(method), policy, tokenizer, cfg, backbone);
}

}  // namespace lvla
