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

#include "lvla/distributed/data_parallel.hpp"
#include "lvla/lifelong/aux_head.hpp"
#include "lvla/lifelong/ewc.hpp"
#include "lvla/lifelong/info_nce.hpp"
#include "lvla/lifelong/learner_config.hpp"
#include "lvla/lifelong/methods.hpp"
#include "lvla/lifelong/objective.hpp"
#include "lvla/lifelong/replay_memory.hpp"
#include "lvla/lifelong/task_data.hpp"
#include "lvla/lifelong/weight_average.hpp"
#include "lvla/optim/optim.hpp"
#include "lvla/policy/vla_policy.hpp"
#include "lvla/io/atomic_file.hpp"
#include "lvla/io/replay_io.hpp"
#include "lvla/replay/replay.hpp"

namespace lvla {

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
  /// \brief Tasks finished (end_task calls, or restored by load_state).
  virtual int tasks_done() const = 0;
  /// \brief Writes / restores everything needed to continue the stream bit-identically, as one
  /// snapshot directory (io/snapshot.hpp): `extra_files` (name -> contents, e.g. the caller's run
  /// record) become part of it, covered by the same manifest.
  virtual void save_state(const std::string& dir, const std::map<std::string, std::string>& extra_files) const = 0;
  void save_state(const std::string& dir) const { save_state(dir, {}); }
  virtual void load_state(const std::string& dir) = 0;
  /// \brief Hands a finished task's data back to a resumed learner (Joint trains on it again;
  /// other methods ignore it).
  virtual void restore_seen_task(const TaskData<S>& data) = 0;
  /// \brief The gate's mean alpha per remembered task id (dual LoRA with a prefix cache; empty
  /// for other methods): how the gate routes every task it remembers.
  virtual std::map<std::int64_t, double> gate_alpha_by_task() = 0;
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
        memory_(method.replay, cfg.memory) {
    cfg_.validate();
    LVLA_CHECK(cfg_.micro_batches == 1 || !method.info_nce, "Learner: ", method.name, "'s InfoNCE anchor contrasts "
               "the rows of the whole batch; set LearnerConfig::micro_batches to 1 (got ", cfg_.micro_batches, ")");
    PolicyConfig pc = policy_config(method, base, cfg);
    cfg_.augment.validate(pc.image_size);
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
  /// \brief The optimizer of the policy's parameters (its per-group step counts and moments).
  const AdamW<S>& optimizer() const { return *opt_; }
  int tasks_done() const override { return tasks_done_; }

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
      for (auto it = context_of_.begin(); it != context_of_.end();)
        it = it->first == &data ? std::next(it) : context_of_.erase(it);
    }
    start_average();
  }

  StepLosses train_step() override {
    LVLA_CHECK(!average_.swapped(), "Learner::train_step: the averaged weights are swapped in; call "
               "swap_averaged_weights() again to put the trained ones back first");
    const StepLosses L = compute_gradients();
    // a non-finite gradient would step every weight into NaN: stop with the step's place instead
    const double norm = clip_grad_norm(policy_->params(), cfg_.grad_clip);
    const double aux_norm = aux_ ? clip_grad_norm(aux_->store(), cfg_.grad_clip) : 0.0;
    LVLA_CHECK(std::isfinite(norm) && std::isfinite(aux_norm), "Learner::train_step: the ",
               std::isfinite(norm) ? "auxiliary head's " : "", "gradient at step ", step_in_task_ + 1,
               " of task ", tasks_done_ + 1, " is not finite (norm ", std::isfinite(norm) ? aux_norm : norm,
               ", loss ", L.total, "); the weights were not updated. Lower the learning rates or check the task's data");
    ++step_in_task_;
    opt_->step(policy_->params(), lr_factor(step_in_task_));
    if (aux_) aux_->optimizer().step(aux_->store(), lr_factor(step_in_task_));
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
  double ema_decay_at(int step) const { return lvla::ema_decay_at(cfg_.ema_decay, cfg_.ema_warmup, step); }

  /// \brief Exchanges the trained weights with their moving average (LearnerConfig::ema_decay),
  /// e.g. to evaluate the average in the middle of a task; a second call exchanges them back.
  /// Only during a task (end_task commits the average) and only with ema_decay > 0.
  void swap_averaged_weights() {
    LVLA_CHECK(cfg_.ema_decay > 0, "Learner::swap_averaged_weights: the weight average is off (LearnerConfig::ema_decay = 0)");
    LVLA_CHECK(current_ != nullptr, "Learner::swap_averaged_weights: only during a task (end_task already puts the average in place)");
    average_.swap(policy_->params());
  }
  /// \brief True between two swap_averaged_weights() calls.
  bool averaged_weights_swapped() const { return average_.swapped(); }

  /// \brief Which terms of the objective compute_gradients() includes (the tests of eq. 4
  /// compare one backward over everything with separate backward passes per term).
  struct Terms {
    bool new_task = true;  ///< L_new
    bool retention = true; ///< lambda L_rep + beta L_dist (+ the InfoNCE anchor)
  };

  /// \brief Draws a mixed batch and fresh diffusion variables, and leaves the gradients of the
  /// selected terms in the parameter store (zeroed first); no optimizer step. With
  /// LearnerConfig::micro_batches = k, or a communicator of k processes, the batch's gradient is
  /// the sum of its k slices' (sliced_gradients, lvla/distributed/data_parallel.hpp).
  StepLosses compute_gradients(Terms terms = Terms{}) {
    LVLA_CHECK(current_ != nullptr, "Learner::train_step: call begin_task first");
    const PolicyConfig& pc = policy_->config();
    const Index h = pc.horizon, a = pc.action_dim;
    // current samples (all seen tasks for joint training); every process of a data-parallel
    // group draws the whole batch, so the generators stay the same everywhere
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
      memory_.draw(static_cast<std::size_t>(cfg_.batch_replay), rng_, batch_);
    }
    if (cfg_.augment.enabled()) augment_batch();
    rng_.shuffle(batch_);  // current and replay samples shuffled in one mini-batch
    const Index b = static_cast<Index>(batch_.size());
    const MaskedWeights<S> mw = masked_weights<S>(batch_);  // eqs. 11-14 (objective.hpp)
    // fresh diffusion variables for every sample (t', eps' for replay)
    policy_->scheduler().sample_times(rng_, b, times_);
    eps_.resize(b * h, a);
    rng_.fill_normal(eps_);
    const int k = gradient_slices();
    std::vector<ParamStore<S>*> stores{&policy_->params()};
    if (aux_) stores.push_back(&aux_->store());
    const std::vector<double> parts = sliced_gradients<S>(stores, k, comm_.get(), [&](int s) {
      return slice_gradients(k == 1 ? BatchSlice{0, b} : batch_slice(b, k, s), mw, terms);
    });
    StepLosses L;
    L.new_task = parts[0];
    L.replay = parts[1];
    L.distill = parts[2];
    L.nce = parts[3];
    L.aux = parts[4];
    step_alphas_.assign(parts.begin() + 5, parts.end());  // the gate's per-row alphas (dual LoRA)
    if (method_.ewc && !ewc_.empty()) L.ewc = ewc_.penalty(policy_->params(), cfg_.ewc_lambda);
    const double aux_w = aux_ ? cfg_.aux_weight : 0.0;
    L.total = L.new_task + cfg_.lambda * L.replay + cfg_.beta * L.distill + cfg_.info_nce_weight * L.nce + L.ewc +
              aux_w * L.aux;
    return L;
  }

  /// \brief Makes training steps data-parallel over `comm`'s processes (nullptr: this process
  /// alone): each computes one slice of every batch and the slices' gradients are summed over
  /// the group, one Communicator::sum per parameter group, before clipping and the optimizer
  /// step. Every process must hold a learner built the same way (method, configs, seed,
  /// backbone, the same task data) and make the same calls; they then hold the same weights
  /// after every step. N processes reproduce one process with LearnerConfig::micro_batches = N
  /// (bit for bit with two; data_parallel.hpp says why not with more). micro_batches must be 1
  /// or the group's size.
  void set_communicator(std::shared_ptr<Communicator> comm);
  /// \brief The communicator of set_communicator (nullptr: one process).
  Communicator* communicator() const { return comm_.get(); }
  /// \brief The slices each batch's gradient is computed in: the communicator's size, or
  /// LearnerConfig::micro_batches.
  int gradient_slices() const { return comm_ && comm_->size() > 1 ? comm_->size() : cfg_.micro_batches; }

  /// \brief The auxiliary loss's head (LearnerConfig::aux_weight; its one group "aux_head": the
  /// (targets, width) weight, then the bias), or null before the first task or with the loss off.
  ParamStore<S>* aux_head() { return aux_ ? &aux_->store() : nullptr; }

  /// \brief The learner's generator state (tests replay one step with other terms).
  Rng::State rng_state() const { return rng_.state(); }
  void set_rng_state(const Rng::State& st) { rng_.set_state(st); }

  void end_task() override {
    LVLA_CHECK(current_ != nullptr, "Learner::end_task: no task in progress");
    if (cfg_.ema_decay > 0) {  // the average replaces the trained weights from here on
      if (!average_.swapped()) swap_averaged_weights();
      average_.clear();
    }
    const TaskData<S>& data = *current_;
    EncodedPrefix<S> fresh;  // a chosen sample's prefix when the task's were not kept
    const auto encoded = prefix_of_.find(&data);
    memory_.add_task(
        data, cfg_.quota, cfg_.cache_precision, rng_, policy_->config(),
        [&](std::size_t i) -> const EncodedPrefix<S>& {
          if (encoded != prefix_of_.end()) return encoded->second[i];
          const LifelongSample<S>& s = data.samples[i];
          policy_->make_prefix_cache(s.images.data(), texts_.at(s.instruction), fresh.h_pre, fresh.valid, fresh.context,
                                     ws_);
          return fresh;
        },
        [&](const std::string& instruction) -> const TextTokens& { return texts_.at(instruction); },
        [&](std::size_t i) -> const Vec<S>* { return gate_context_of(data, i); });
    if (method_.ewc) update_fisher();
    if (teacher_) teacher_->copy_from(*policy_);
    last_task_id_ = data.task_id;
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
    return memory_.bytes_by_task();
  }

  /// \brief Writes everything needed to continue the stream bit-identically as the snapshot
  /// directory `dir` (between tasks): policy, teacher, optimizer, replay memory, EWC state, the
  /// generators (learner.json) and `extra_files`. The directory appears whole or not at all: it
  /// is staged beside `dir`, its manifest of sizes and checksums is written last and one rename
  /// publishes it (SnapshotWriter; learner_state.hpp). A failed save leaves an existing `dir`
  /// as it was.
  void save_state(const std::string& dir, const std::map<std::string, std::string>& extra_files) const override;
  using Learner<S>::save_state;
  /// \brief Restores a state written by save_state into a learner built with the same method,
  /// policy config and learner config, after checking the snapshot's manifest (a torn or
  /// incomplete snapshot is refused with what is missing or damaged). The data of already
  /// finished tasks is not needed again (except by Joint, which must be handed every seen task
  /// again through restore_seen_task).
  void load_state(const std::string& dir) override;

  /// \brief Adds a task's data to a Joint learner's training set: a finished task's data handed
  /// back to a resumed learner, or, during the first task of an offline Joint run, every other
  /// task of the stream. Each training step draws its samples from the set (draw_joint_sample).
  /// Other methods ignore it.
  void restore_seen_task(const TaskData<S>& data) override {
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
  /// replay mask of that step: the gate's view of current vs replay contexts (every row of the
  /// batch, also when it was computed in slices or data-parallel).
  std::vector<std::pair<double, bool>> last_step_alphas();

  /// \brief Mean gate alpha (over layers and cached samples) per task id, on the frozen
  /// contexts held in the prefix cache (dual LoRA with cached-prefix replay; empty otherwise).
  /// The gate's routing of every task it remembers: a task-aware gate gives the task just
  /// learned a low alpha (short-term pathway) and the older ones a high one.
  std::map<std::int64_t, double> gate_alpha_by_task() override;

  /// \brief Mean gate alpha for one observation's frozen context (dual LoRA only).
  double gate_alpha(const std::uint8_t* images, const std::string& instruction);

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
    if (cfg_.ema_decay > 0) average_.start(policy_->params());
  }
  void update_average() {
    if (cfg_.ema_decay > 0) average_.update(policy_->params(), static_cast<S>(ema_decay_at(step_in_task_)));
  }

  // Encodes a task's instructions once, and with a frozen, un-adapted prefix encoder (h_pre a
  // fixed function of the observation) every sample's prefix once instead of at every step
  // (exactly the same numbers); with adapters on a frozen prefix and a gate, every sample's gate
  // context once (contexts_cached). Already encoded texts and tasks are skipped.
  void encode_task(const TaskData<S>& data);

  // The state and action normalisers from the first task's data (the teacher's alike).
  void fit_normalizers(const TaskData<S>& data);

  // The gate's context standardisation from the first task's frozen contexts (teacher alike).
  void fit_gate_context(const TaskData<S>& data);

  bool prefix_is_frozen() const { return !method_.train_backbone && !policy_->config().adapt_prefix; }

  // Adapters on the prefix of a frozen backbone, read by a gate: raw samples bring their gate
  // context, computed once per sample (encode_task, the raw replay entries), which spares the
  // frozen prefix pass of every step, the teacher's too (exactly the same numbers). Not with
  // augmentation: a context is of the images the step sees.
  bool contexts_cached() const {
    return policy_->gated() && policy_->config().adapt_prefix && !method_.train_backbone && !cfg_.augment.enabled();
  }
  const Vec<S>* gate_context_of(const TaskData<S>& task, std::size_t idx) const {
    const auto it = context_of_.find(&task);
    return it == context_of_.end() ? nullptr : &it->second[idx];
  }

  // The batch's inputs (definitions in learner_batch.hpp): a current-task sample (its
  // precomputed prefix when the prefix encoder is frozen and no augmentation asks for images,
  // else raw), a raw sample, the augmented images of every sample that has them
  // (LearnerConfig::augment) and the tied alphas (MethodSpec::gate_tied_to_replay).
  PolicySample<S> current_policy_sample(const TaskData<S>& task, std::size_t idx) const;
  PolicySample<S> raw_policy_sample(const LifelongSample<S>& s, bool replay) const;
  void augment_batch();
  void tie_alphas_to_replay(const std::vector<PolicySample<S>>& batch);

  // The gradient of rows [sl.begin, sl.end) of this step's batch, each term weighted for the
  // whole batch (mw), added to the zeroed gradients; returns {L_new, L_rep, L_dist, L_nce, L_aux,
  // then each row's mean gate alpha (dual LoRA; 0 outside the slice)}, which add up over the
  // slices (learner_parallel.hpp).
  std::vector<double> slice_gradients(BatchSlice sl, const MaskedWeights<S>& mw, const Terms& terms);
  // The teacher's prediction v_teacher_ (B*H, A) on the rows its distillation weighs (w > 0), 0
  // on the others (the teacher runs on those rows only; exactly the same numbers).
  void teacher_forward(const std::vector<PolicySample<S>>& batch, const std::vector<double>& times, const Mat<S>& eps,
                       const Vec<S>& w);

  std::size_t replay_size() const { return memory_.size(); }

  // The InfoNCE anchor on the replay rows (info_nce.hpp); fills d_pooled (B, C) with mu times
  // dL/d(student features).
  double info_nce(Mat<S>& d_pooled) {
    Mat<S> fs, ft;
    policy_->pooled_action_features(ws_, fs);
    teacher_->pooled_action_features(teacher_ws_, ft);
    std::vector<Index> rows;
    for (Index i = 0; i < static_cast<Index>(batch_.size()); ++i)
      if (batch_[static_cast<std::size_t>(i)].replay) rows.push_back(i);
    return info_nce_loss(fs, ft, rows, cfg_.info_nce_temperature, static_cast<S>(cfg_.info_nce_weight), d_pooled);
  }

  // Online EWC: F = gamma F_old + F_task (squared gradients of the task loss averaged over
  // batches), anchor theta* = the parameters at the end of the task.
  void update_fisher() {
    ParamStore<S>& st = policy_->params();
    std::map<std::string, Vec<S>> fisher;
    for (const auto& g : st.groups())
      if (!g.options.frozen) fisher[g.name] = Vec<S>::Zero(g.size());
    for (int k = 0; k < cfg_.ewc_batches; ++k) {
      std::vector<PolicySample<S>> b;
      for (int i = 0; i < cfg_.batch_current; ++i)
        b.push_back(raw_policy_sample(current_->samples[rng_.uniform_int(current_->samples.size())], false));
      st.zero_grad();
      Vec<S> w = Vec<S>::Constant(static_cast<Index>(b.size()), S(1) / S(b.size()));
      policy_->train_step(b, w, rng_, ws_);
      for (auto& kv : fisher) kv.second += st.group(kv.first).grad.array().square().matrix() / S(cfg_.ewc_batches);
    }
    ewc_.absorb(fisher, st, cfg_.ewc_gamma);
    st.zero_grad();
  }

  // With the auxiliary loss on: every sample of `data` must carry a target of one size (the
  // head's, once it exists); builds the head on the first task and standardises the task's
  // targets with its own per-entry mean and spread (spreads below 1e-6 count as 1). Its callers
  // have run check_task_data first, so `data` holds samples.
  void check_aux_targets(const TaskData<S>& data);

  const Vec<S>* aux_target(const TaskData<S>& task, std::size_t idx) const {
    auto it = aux_of_.find(&task);
    return it == aux_of_.end() ? nullptr : &it->second[idx];
  }

  // A task's data must hold samples of the policy's shapes: every entry point that takes a
  // task's data (begin_task, restore_seen_task) refuses anything else before it is stored.
  void check_task_data(const TaskData<S>& data, const char* who) const;

  // Mean over the current samples (weights w_new) of the head's squared error per entry; adds
  // k (this step's weight, 0 where the new-task term is masked out) times its gradient to
  // d_pooled (the pooled action features') and to the head (aux_head.hpp).
  double aux_loss(const std::vector<PolicySample<S>>& batch, const Vec<S>& w_new, S k, Mat<S>& d_pooled) {
    Mat<S> f;
    policy_->pooled_action_features(ws_, f);
    if (d_pooled.size() == 0) d_pooled = Mat<S>::Zero(f.rows(), f.cols());
    std::vector<const Vec<S>*> y;
    for (const PolicySample<S>& p : batch) y.push_back(p.aux);
    return aux_->loss_and_backward(f, y, w_new, k, d_pooled);
  }

  MethodSpec method_;
  LearnerConfig cfg_;
  Rng rng_, eval_rng_;
  std::unique_ptr<VlaPolicy<S>> policy_, teacher_;
  std::unique_ptr<AdamW<S>> opt_;
  PolicyWorkspace<S> ws_, teacher_ws_, eval_ws_;
  ReplayMemory<S> memory_;  // eqs. 8-10
  const TaskData<S>* current_ = nullptr;
  std::vector<const TaskData<S>*> seen_;
  std::map<const TaskData<S>*, std::vector<EncodedPrefix<S>>> prefix_of_;  // frozen prefixes of training data
  std::map<const TaskData<S>*, std::vector<Vec<S>>> context_of_;           // their gate contexts (contexts_cached)
  std::map<const TaskData<S>*, std::vector<Vec<S>>> aux_of_;      // standardised auxiliary targets
  std::unique_ptr<AuxHead<S>> aux_;
  std::map<std::string, TextTokens> texts_;
  std::vector<PolicySample<S>> batch_;
  std::vector<PolicySample<S>> slice_batch_;  // a slice of batch_ (micro-batches, data-parallel)
  std::vector<double> slice_times_;
  Mat<S> slice_eps_;
  std::vector<double> step_alphas_;  // the last step's mean gate alpha per row of batch_ (dual LoRA)
  std::shared_ptr<Communicator> comm_;  // set_communicator: data-parallel steps
  std::vector<std::vector<std::uint8_t>> augmented_;  // LearnerConfig::augment: this step's images
  std::vector<double> times_;
  Mat<S> eps_, v_, target_, dv_, v_teacher_, teacher_target_;
  std::vector<PolicySample<S>> teacher_batch_;  // teacher_forward's rows
  std::vector<double> teacher_times_;
  Mat<S> teacher_eps_, teacher_v_rows_;
  OnlineEwc<S> ewc_;
  WeightAverage<S> average_;  // LearnerConfig::ema_decay
  Vec<S> backbone_before_;
  int tasks_done_ = 0;
  std::int64_t last_task_id_ = -1;  // the task finished last (the teacher's newest), -1 before the first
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

// The definitions of what the learner derives from a task's data, of the batch's inputs, of the
// sliced (data-parallel) gradients, of save_state and load_state, and of the gate diagnostics.
#include "lvla/lifelong/learner_batch.hpp"
#include "lvla/lifelong/learner_data.hpp"
#include "lvla/lifelong/learner_parallel.hpp"
#include "lvla/lifelong/learner_state.hpp"
#include "lvla/lifelong/gate_diagnostics.hpp"
