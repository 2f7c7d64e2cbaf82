// The policy F_Theta of the paper (section 3), a pi0-style VLA in miniature:
//   prefix encoder E_pre: image patches (+ learned positions) and instruction words through a
//     bidirectional transformer -> h_pre (T_pre, C);
//   suffix encoder E_suf: a state token (linear) and H action tokens (noisy action -> linear,
//     concatenated with the sin/cos time embedding, a 2-layer SiLU MLP);
//   action decoder D: transformer layers whose attention reads [h_pre ; suffix] under the pi0
//     mask (the prefix through per-layer keys/values), then a projection to the action dims.
// It predicts the flow-matching velocity (or DDPM epsilon) of the normalised action chunk.
// Decoding works from a given h_pre (cached-prefix replay); the gate context is
// c = mean over valid tokens of the frozen backbone's h_pre (adapters bypassed, eq. 5).
// The backbone lives in parameter group "backbone"; adapters (lvla/lora) ride on the attention
// and MLP linears of the decoder (and, by config, of the prefix encoder). Not thread-safe: one
// workspace per thread (PolicyWorkspace); the model itself is only read during forward passes.
#pragma once

#include <cmath>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "lvla/core/param_store.hpp"
#include "lvla/io/safetensors.hpp"
#include "lvla/diffusion/scheduler.hpp"
#include "lvla/lora/adapted_linear.hpp"
#include "lvla/nn/nn.hpp"
#include "lvla/policy/config.hpp"
#include "lvla/policy/normalizer.hpp"
#include "lvla/policy/sample.hpp"
#include "lvla/policy/tokenizer.hpp"

namespace lvla {

template <class S>
class VlaPolicy {
 public:
  static constexpr const char* kBackbone = "backbone";
  static constexpr const char* kFormat = "lvla.policy";
  static constexpr const char* kFormatVersion = "1";

  /// \brief Builds and initialises a policy (backbone from `seed`, adapters PEFT-initialised).
  VlaPolicy(const PolicyConfig& config, const WordTokenizer& tokenizer, std::uint64_t seed = 0)
      : cfg_(config), tokenizer_(tokenizer), scheduler_(config.scheduler) {
    cfg_.vocab_size = tokenizer_.size();
    cfg_.adapter.context_dim = cfg_.width;
    cfg_.validate();
    state_norm_ = Normalizer(cfg_.state_dim);
    action_norm_ = Normalizer(cfg_.action_dim);
    build();
    Rng rng(seed);
    init_backbone(rng);
    if (adapters_) adapters_->init(rng);
  }
  VlaPolicy(const VlaPolicy&) = delete;
  VlaPolicy& operator=(const VlaPolicy&) = delete;

  const PolicyConfig& config() const { return cfg_; }
  const WordTokenizer& tokenizer() const { return tokenizer_; }
  const NoiseScheduler<S>& scheduler() const { return scheduler_; }
  ParamStore<S>& params() { return store_; }
  const ParamStore<S>& params() const { return store_; }
  AdapterSet<S>* adapters() { return adapters_.get(); }
  Normalizer& state_normalizer() { return state_norm_; }
  Normalizer& action_normalizer() { return action_norm_; }
  const Normalizer& state_normalizer() const { return state_norm_; }
  const Normalizer& action_normalizer() const { return action_norm_; }

  /// \brief Fits the state / action normalisers from training data: states (N, Ds), actions (M, A).
  void fit_normalizers(const CRef<S>& states, const CRef<S>& actions) {
    check_cols("VlaPolicy::fit_normalizers: states", states.cols(), cfg_.state_dim);
    check_cols("VlaPolicy::fit_normalizers: actions", actions.cols(), cfg_.action_dim);
    state_norm_ = Normalizer::fit<S>(cfg_.state_normalization, states);
    action_norm_ = Normalizer::fit<S>(cfg_.action_normalization, actions);
  }

  /// \brief Makes the backbone trainable (sequential fine-tuning of all weights) or frozen.
  void set_backbone_trainable(bool trainable) { set_trainable(trainable, trainable); }

  /// \brief Makes the action expert trainable (the state / action projections, the action-time
  /// MLP, the decoder and its output head) while the prefix encoder stays frozen, so frozen
  /// prefix features stay valid and can still be cached; `false` freezes it again (and the prefix).
  void set_decoder_trainable(bool trainable) { set_trainable(false, trainable); }

  /// \brief Whether the prefix encoder's own weights are trained (set_backbone_trainable).
  bool backbone_trainable() const { return backbone_trainable_; }
  /// \brief Whether the action expert's own weights are trained (either setter).
  bool decoder_trainable() const { return decoder_trainable_; }

  /// \brief Encodes an instruction with the model's tokenizer.
  TextTokens encode_text(const std::string& instruction) const {
    TextTokens t;
    tokenizer_.encode(instruction, static_cast<int>(cfg_.max_text_tokens), t.ids, t.valid);
    return t;
  }

  // ---- prefix ----------------------------------------------------------------------------

  /// \brief Runs E_pre on `n` raw samples: images[b] (cameras*S*S*3 bytes), texts[b].
  /// Leaves h (n*T_pre, C) and valid (n, T_pre). `bypass` runs the frozen backbone only.
  void encode_prefix(const std::vector<const std::uint8_t*>& images, const std::vector<const TextTokens*>& texts,
                     Mat<S>& h, Mask& valid, TransformerCache<S>& cache, PolicyWorkspace<S>& ws,
                     bool bypass) const;

  /// \brief c = mean over the valid tokens of h (n*T_pre, C) that PolicyConfig::gate_pool
  /// selects (all, or the instruction's) -> out (n, C).
  void pool_context(const Mat<S>& h, const Mask& valid, Mat<S>& out) const;

  /// \brief The gate's context of one raw observation: the mean of the frozen backbone's h_pre
  /// (adapters bypassed) over the tokens PolicyConfig::gate_pool selects, (C). A fixed function
  /// of the observation while the backbone stays frozen, so a caller may compute it once and
  /// hand it in with the sample (PolicySample::context).
  Vec<S> gate_context(const std::uint8_t* images, const TextTokens& text, PolicyWorkspace<S>& ws) const;

  /// \brief True when the adapters read a gate context (dual LoRA, experts).
  bool gated() const {
    return adapters_ && (adapters_->kind() == AdapterKind::DualLora || adapters_->kind() == AdapterKind::Experts);
  }

  /// \brief Cached-prefix entry for one raw sample: h_pre (T_pre, C), validity and context.
  void make_prefix_cache(const std::uint8_t* images, const TextTokens& text, Mat<S>& h_pre,
                         std::vector<unsigned char>& valid, Vec<S>& context, PolicyWorkspace<S>& ws) const;

  // ---- training ----------------------------------------------------------------------------

  /// \brief Forward pass on a mixed batch at given times (B) and noise eps (B*H, A), with the
  /// actions normalised inside. Writes the prediction v (B*H, A) and the regression target
  /// target (B*H, A) of the scheduler; keeps what backward() needs in ws.
  void forward(const std::vector<PolicySample<S>>& batch, const std::vector<double>& times, const Mat<S>& eps,
               Mat<S>& v, Mat<S>& target, PolicyWorkspace<S>& ws) const {
    const Index b = static_cast<Index>(batch.size()), h = cfg_.horizon, a = cfg_.action_dim;
    LVLA_CHECK(b > 0, "VlaPolicy::forward: empty batch");
    LVLA_CHECK(static_cast<Index>(times.size()) == b, "VlaPolicy::forward: ", times.size(), " times for ", b, " samples");
    check_shape("VlaPolicy::forward: eps", eps.rows(), eps.cols(), b * h, a);
    Mat<S> y(b * h, a);  // normalised clean actions
    ensure_shape(ws.state_n, b, cfg_.state_dim);
    for (Index i = 0; i < b; ++i) {
      const PolicySample<S>& s = batch[static_cast<std::size_t>(i)];
      check_shape("VlaPolicy::forward: sample actions", s.actions.rows(), s.actions.cols(), h, a);
      LVLA_CHECK(s.state.size() == cfg_.state_dim, "VlaPolicy::forward: sample ", i, " state has ", s.state.size(),
                 " features, expected ", cfg_.state_dim);
      LVLA_CHECK(s.state.allFinite() && s.actions.allFinite(), "VlaPolicy::forward: sample ", i,
                 " has a non-finite ", s.state.allFinite() ? "action" : "state", " value");
      y.middleRows(i * h, h) = s.actions;
      ws.state_n.row(i) = s.state.transpose();
    }
    action_norm_.normalize(y);
    state_norm_.normalize(ws.state_n);
    scheduler_.add_noise(y, eps, times, ws.x_t);
    scheduler_.target(y, eps, times, target);
    prepare_prefix(batch, ws);
    ensure_size(ws.times, b);
    for (Index i = 0; i < b; ++i) ws.times[i] = static_cast<S>(times[static_cast<std::size_t>(i)]);
    decode(ws, true);
    v = ws.v;
  }

  /// \brief Backward from dL/dv (B*H, A): adds gradients into the trainable groups (adapters
  /// route by the batch's replay mask), including the prefix encoder when it is trainable.
  /// \param d_pooled  optional dL/d(pooled action features) (B, C), for losses on
  ///                  pooled_action_features() (the Info-VLA-style anchor)
  void backward(const Mat<S>& dv, PolicyWorkspace<S>& ws, const Mat<S>* d_pooled = nullptr) const {
    const Index b = ws.batch, h = cfg_.horizon, c = cfg_.width, ts = cfg_.suffix_tokens(), tp = cfg_.prefix_tokens();
    check_shape("VlaPolicy::backward: dv", dv.rows(), dv.cols(), b * h, cfg_.action_dim);
    if (!adapters_ && !backbone_trainable_ && !decoder_trainable_) return;  // nothing learns
    AdapterContext<S>& actx = ws.actx_dec;
    // forward: v = action_out(dec_out[action rows])
    ensure_shape(ws.d_act_rows, b * h, c);
    ws.d_act_rows.setZero();
    if (d_pooled) {
      // forward: pooled.row(i) = mean of the H action rows of sample i
      check_shape("VlaPolicy::backward: d_pooled", d_pooled->rows(), d_pooled->cols(), b, c);
      for (Index i = 0; i < b; ++i) ws.d_act_rows.middleRows(i * h, h).rowwise() += d_pooled->row(i) / S(h);
    }
    linear_backward(action_out_, ws.act_rows, dv, &ws.d_act_rows, ws.c_aout, actx, ws.gemm);
    ensure_shape(ws.d_dec_out, b * ts, c);
    ws.d_dec_out.setZero();
    for (Index i = 0; i < b; ++i) ws.d_dec_out.middleRows(i * ts + 1, h) = ws.d_act_rows.middleRows(i * h, h);
    ensure_shape(ws.d_suffix, b * ts, c);
    ws.d_suffix.setZero();
    transformer_backward(decoder_cfg_, decoder_, ws.dec_cache, &ws.mem, ws.d_dec_out, ws.d_suffix, actx, ws.gemm);
    const bool prefix_grad = ws.raw > 0 && (backbone_trainable_ || (cfg_.adapt_prefix && adapters_));
    if (prefix_grad) {
      ensure_shape(ws.d_h_pre, b * tp, c);
      ws.d_h_pre.setZero();
    }
    AdapterContext<S> mctx = actx;
    transformer_memory_backward(decoder_cfg_, decoder_, ws.mem, prefix_grad ? &ws.d_h_pre : nullptr, mctx, ws.gemm);
    // forward: suffix = [state_proj(state); action_time_mlp([action_in(x_t), temb])]
    ensure_shape(ws.d_state_tok, b, c);
    ensure_shape(ws.d_act_emb, b * h, c);
    for (Index i = 0; i < b; ++i) {
      ws.d_state_tok.row(i) = ws.d_suffix.row(i * ts);
      ws.d_act_emb.middleRows(i * h, h) = ws.d_suffix.middleRows(i * ts + 1, h);
    }
    AdapterContext<S> none;
    linear_backward(state_proj_, ws.state_n, ws.d_state_tok, nullptr, ws.c_state, none, ws.gemm);
    // dL/d[action_in(x_t), temb] is needed only for action_in's weights (temb has none)
    const bool action_in_grad = action_in_.trainable;
    if (action_in_grad) {
      ensure_shape(ws.d_cat, b * h, 2 * c);
      ws.d_cat.setZero();
    }
    mlp_backward(mlp_cfg_, action_mlp_, ws.cat, ws.c_mlp, ws.d_act_emb, action_in_grad ? &ws.d_cat : nullptr, actx,
                 ws.gemm);
    if (action_in_grad) linear_backward(action_in_, ws.x_t, ws.d_cat.leftCols(c), nullptr, ws.c_ain, none, ws.gemm);
    if (prefix_grad) backward_prefix(ws);
    if (adapters_) adapters_->backward_end(ws.adapters);
  }

  /// \brief Mean of the decoder's action-token features per sample (B, C) of the last forward.
  void pooled_action_features(const PolicyWorkspace<S>& ws, Mat<S>& out) const {
    const Index b = ws.batch, h = cfg_.horizon;
    ensure_shape(out, b, cfg_.width);
    for (Index i = 0; i < b; ++i) out.row(i) = ws.act_rows.middleRows(i * h, h).colwise().mean();
  }

  /// \brief Draws t and eps per sample, runs forward, the weighted MSE (weights (B)) and backward.
  /// Returns sum_b w_b loss_b; per_sample (B) receives each sample's mean squared error.
  S train_step(const std::vector<PolicySample<S>>& batch, const Vec<S>& weights, Rng& rng, PolicyWorkspace<S>& ws,
               Vec<S>* per_sample = nullptr) const {
    const Index b = static_cast<Index>(batch.size());
    LVLA_CHECK(weights.size() == b, "VlaPolicy::train_step: ", weights.size(), " weights for ", b, " samples");
    std::vector<double> times;
    scheduler_.sample_times(rng, b, times);
    Mat<S> eps(b * cfg_.horizon, cfg_.action_dim);
    rng.fill_normal(eps);
    return train_step(batch, weights, times, eps, ws, per_sample);
  }

  /// \brief The same with the diffusion variables given: times (B) and noise eps (B*H, A), e.g.
  /// one slice of a batch whose variables were drawn for the whole batch (data-parallel steps,
  /// lvla/distributed/data_parallel.hpp). Adds the gradient to the parameters' buffers.
  S train_step(const std::vector<PolicySample<S>>& batch, const Vec<S>& weights, const std::vector<double>& times,
               const Mat<S>& eps, PolicyWorkspace<S>& ws, Vec<S>* per_sample = nullptr) const {
    const Index b = static_cast<Index>(batch.size());
    LVLA_CHECK(weights.size() == b, "VlaPolicy::train_step: ", weights.size(), " weights for ", b, " samples");
    Mat<S> v, target, dv;
    forward(batch, times, eps, v, target, ws);
    const S loss = mse_loss<S>(v, target, weights, per_sample, &dv);
    backward(dv, ws);
    return loss;
  }

  // ---- inference ---------------------------------------------------------------------------

  /// \brief The model's prediction v (B*H, A) at normalised noisy actions x_t (B*H, A) and times
  /// (B), recomputing the prefix and its keys/values from scratch (the slow reference of the
  /// cached decoding in act()). States of the batch are raw; actions are ignored.
  void velocity(const std::vector<PolicySample<S>>& batch, const Mat<S>& x_t, const std::vector<double>& times,
                Mat<S>& v, PolicyWorkspace<S>& ws) const {
    const Index b = static_cast<Index>(batch.size());
    LVLA_CHECK(b > 0 && static_cast<Index>(times.size()) == b, "VlaPolicy::velocity: need one time per sample");
    check_shape("VlaPolicy::velocity: x_t", x_t.rows(), x_t.cols(), b * cfg_.horizon, cfg_.action_dim);
    ensure_shape(ws.state_n, b, cfg_.state_dim);
    for (Index i = 0; i < b; ++i) {
      const PolicySample<S>& s = batch[static_cast<std::size_t>(i)];
      LVLA_CHECK(s.state.size() == cfg_.state_dim, "VlaPolicy::velocity: sample ", i, " state has ", s.state.size(),
                 " features, expected ", cfg_.state_dim);
      ws.state_n.row(i) = s.state.transpose();
    }
    state_norm_.normalize(ws.state_n);
    prepare_prefix(batch, ws);
    ws.x_t = x_t;
    ensure_size(ws.times, b);
    for (Index i = 0; i < b; ++i) ws.times[i] = static_cast<S>(times[static_cast<std::size_t>(i)]);
    decode(ws, true);
    v = ws.v;
  }

  /// \brief Samples an action chunk (H, A), unnormalised, for one observation: encodes the
  /// prefix once, keeps its keys/values, then runs inference_steps() denoising passes of the
  /// suffix only. The same as act_batch() of this one observation.
  Mat<S> act(const std::uint8_t* images, const TextTokens& text, const Vec<S>& state, Rng& rng,
             PolicyWorkspace<S>& ws) const {
    LVLA_CHECK(images != nullptr, "VlaPolicy::act: no images");
    std::vector<PolicySample<S>> one(1);
    one[0].images = images;
    one[0].text = text;
    one[0].state = state;
    std::vector<Mat<S>> out = act_batch(one, {&rng}, ws);
    return std::move(out[0]);
  }

  /// \brief Samples one action chunk (H, A), unnormalised, for each of B observations in one
  /// batched pass: one prefix encoding of all B, then inference_steps() decoder passes of B*H rows.
  /// Observation i takes its images (or cached prefix), text and raw state from obs[i] (actions
  /// are ignored) and draws its noise from *rngs[i] exactly as act() would, so its chunk equals
  /// act() of that observation with that generator bit for bit, whatever the other observations
  /// (every row of the batched pass gets the lone row's bits: docs/architecture.md, batch
  /// invariance; tested). One generator may serve several observations (they then draw in
  /// turn, which is not act()'s order).
  ///
  /// Performance: the decoder's products have B*H rows instead of H, which is where batching
  /// pays (docs/benchmarks.md: act of 16 observations against 16 calls of act()).
  std::vector<Mat<S>> act_batch(const std::vector<PolicySample<S>>& obs, const std::vector<Rng*>& rngs,
                                PolicyWorkspace<S>& ws) const;

  /// \brief Step 1 of sampling by hand: encodes the prefixes of B observations (as act_batch()
  /// takes them), computes the gate and the decoder's memory (the prefix keys/values) once, and
  /// normalises the states, all into ws. denoise_velocity() and denoise_step() then decode
  /// against it; ws holds one sampling at a time (a forward or another begin_sampling on ws
  /// replaces it, and later denoising calls on it are refused).
  void begin_sampling(const std::vector<PolicySample<S>>& obs, PolicyWorkspace<S>& ws) const;

  /// \brief The initial noise of B chunks, x (B*H, A) in normalised units: block i from *rngs[i]
  /// as act() draws it (standard normal, times sampling_temperature()).
  void initial_noise(Mat<S>& x, const std::vector<Rng*>& rngs) const;

  /// \brief One network evaluation against the sampling begin_sampling() prepared in ws: the
  /// prediction v (B*H, A) of the scheduler's target at normalised noisy actions x (B*H, A) and
  /// time t (flow time in [0, 1], or a DDPM/DDIM time) for every sample.
  void denoise_velocity(const Mat<S>& x, double t, Mat<S>& v, PolicyWorkspace<S>& ws) const;

  /// \brief Denoising step k of inference_steps(): evaluates the network at timesteps()[k] and
  /// moves x (B*H, A) to timesteps()[k + 1] with the scheduler's update; a stochastic update
  /// (DDPM) draws sample i's noise from *rngs[i]. act_batch() is initial_noise() and these steps
  /// for k = 0, 1, ..., then unnormalising.
  void denoise_step(Mat<S>& x, int k, const std::vector<Rng*>& rngs, PolicyWorkspace<S>& ws) const;

  /// \brief The scheduler's time grid: network evaluation k happens at timesteps()[k].
  const std::vector<double>& timesteps() const { return scheduler_.timesteps(); }

  /// \brief Scale of the initial noise act() starts from: 1 (default) samples the learned action
  /// distribution, 0 starts every chunk from the prior's mean (deterministic with flow matching
  /// and DDIM at eta 0; DDPM's later steps still draw fresh noise). An inference setting, not
  /// saved in checkpoints.
  /// \throws lvla::Error unless 0 <= t <= 10.
  void set_sampling_temperature(double t) {
    LVLA_CHECK(std::isfinite(t) && t >= 0.0 && t <= 10.0, "VlaPolicy::set_sampling_temperature: expected 0 <= t <= 10, got ", t);
    temperature_ = t;
  }
  double sampling_temperature() const { return temperature_; }

  /// \brief Merged sampling: begin_sampling folds each decoder layer's adapter into a weight
  /// once per observation (W0 + g B A for a single LoRA, shared by the batch; W0 + g ((1 - alpha)
  /// B_sh A_sh + alpha B_lg A_lg) per observation for the dual LoRA, whose gate depends only on
  /// the prefix), so the denoising steps run the frozen layers' products alone. The chunk equals
  /// the unmerged one up to float rounding (not bit for bit), and act_batch still equals act of
  /// each observation bit for bit in either mode. Faster at batch 1; with the dual LoRA, large
  /// batches lose the shared-weight products (one product per observation), so it is off by
  /// default. Experts always run unmerged. An inference setting, not saved in checkpoints.
  void set_merged_sampling(bool on) { merged_sampling_ = on; }
  bool merged_sampling() const { return merged_sampling_; }

  /// \brief Sets how many network evaluations sampling takes (the config's
  /// SchedulerConfig::inference_steps, 10 by default): the same learned velocity field (or noise
  /// model) integrated on a finer or coarser time grid. Training is unaffected, and config() and
  /// saved checkpoints keep the trained config's value. DDPM / DDIM allow at most train_steps.
  void set_inference_steps(int n) {
    LVLA_CHECK(n >= 1, "VlaPolicy::set_inference_steps: expected at least 1 network evaluation, got ", n);
    SchedulerConfig c = cfg_.scheduler;
    c.inference_steps = n;
    scheduler_ = NoiseScheduler<S>(c);  // validates (DDPM / DDIM: n <= train_steps)
  }
  /// \brief The network evaluations sampling takes (set_inference_steps, or the config's).
  int inference_steps() const { return scheduler_.num_inference_steps(); }

  // ---- checkpoints -------------------------------------------------------------------------

  /// \brief Saves config, vocabulary, normalisers, backbone and adapters to one safetensors file
  /// (atomic write).
  void save(const std::string& path, const Metadata& extra = {}) const;

  /// \brief Reads a checkpoint's config and vocabulary (to build a matching policy).
  static std::pair<PolicyConfig, WordTokenizer> read_checkpoint_header(const std::string& path);
  /// \brief The same from a checkpoint already read (safetensors_load); `path` names it in errors.
  static std::pair<PolicyConfig, WordTokenizer> read_checkpoint_header(const SafetensorsContents& f,
                                                                       const std::string& path);

  /// \brief The policy a checkpoint holds, whole: built from its own config and vocabulary
  /// (read_checkpoint_header), then loaded (load). Throws lvla::Error naming the file when it
  /// is missing, not a policy checkpoint, or damaged. To change the config first (other
  /// adapters on a pretrained backbone), use read_checkpoint_header and load(path, true).
  static std::unique_ptr<VlaPolicy> from_checkpoint(const std::string& path);

  /// \brief Loads a whole checkpoint (backbone, adapters, normalisers) into this policy; the
  /// checkpoint must have been saved from the same config. With `backbone_only`, loads only the
  /// backbone (the lifelong stream starts from a pretrained backbone with fresh adapters); then
  /// only the backbone's shape must match.
  void load(const std::string& path, bool backbone_only = false);
  /// \brief load() from a checkpoint already read (safetensors_load), so a caller that also
  /// needs its header or metadata reads the file once; `path` names it in errors.
  void load(const SafetensorsContents& f, const std::string& path, bool backbone_only = false);

  /// \brief The shared gate of a dual-LoRA policy (nullptr for other adapter kinds).
  GateBank<S>* gate() { return adapters_ ? adapters_->gate() : nullptr; }
  const GateBank<S>* gate() const { return adapters_ ? adapters_->gate() : nullptr; }

  /// \brief Copies all parameter values and normalisers from a policy of the same structure
  /// (the teacher snapshot of the lifelong learner).
  void copy_from(const VlaPolicy& other) {
    store_.copy_values_from(other.store_);
    state_norm_ = other.state_norm_;
    action_norm_ = other.action_norm_;
    if (GateBank<S>* g = gate()) {
      const GateBank<S>* og = other.gate();
      if (og && og->context_normalized()) g->set_context_normalization(og->context_center(), og->context_spread());
      else g->clear_context_normalization();
    }
  }

  /// \brief Scalars trained: the unfrozen groups', less the frozen prefix encoder's when only
  /// the action expert of the backbone trains (set_decoder_trainable).
  Index trainable_parameters() const {
    Index n = store_.count_trainable();
    if (decoder_trainable_ && !backbone_trainable_) {
      const std::size_t backbone = store_.group_id(kBackbone);  // (prefix adapters train: kept)
      for (const ParamTensorInfo& t : store_.tensors())
        if (t.group == backbone && t.name.rfind("prefix.", 0) == 0) n -= t.size();
    }
    return n;
  }

 private:
  void build() {
    store_.add_group(kBackbone, {1e-4, 0.0, true});
    const Index c = cfg_.width;
    prefix_cfg_ = TransformerConfig{cfg_.block(), cfg_.prefix_layers, true};
    decoder_cfg_ = TransformerConfig{cfg_.block(), cfg_.decoder_layers, true};
    mlp_cfg_ = MlpConfig{2 * c, c, c, MlpKind::Silu, true};
    linear_register(store_, kBackbone, "prefix.patch_embed", cfg_.patch_features(), c, true, patch_embed_);
    store_.add(kBackbone, "prefix.patch_pos", cfg_.image_tokens(), c, &patch_pos_, &dpatch_pos_);
    embedding_register(store_, kBackbone, "prefix.token_embed", cfg_.vocab_size, c, tok_emb_, &dtok_emb_);
    transformer_register(store_, kBackbone, "prefix.encoder", prefix_cfg_, prefix_);
    linear_register(store_, kBackbone, "suffix.state_proj", cfg_.state_dim, c, true, state_proj_);
    linear_register(store_, kBackbone, "suffix.action_in", cfg_.action_dim, c, true, action_in_);
    mlp_register(store_, kBackbone, "suffix.action_time_mlp", mlp_cfg_, action_mlp_);
    transformer_register(store_, kBackbone, "decoder", decoder_cfg_, decoder_);
    linear_register(store_, kBackbone, "decoder.action_out", c, cfg_.action_dim, true, action_out_);
    if (cfg_.adapter.kind != AdapterKind::None) {
      adapters_ = std::make_unique<AdapterSet<S>>(cfg_.adapter);
      if (cfg_.adapt_prefix) attach_transformer(prefix_, "prefix.encoder");
      attach_transformer(decoder_, "decoder");
      if (cfg_.adapt_action_mlp) {
        adapters_->attach(action_mlp_.up, "suffix.action_time_mlp.up", 2 * c, c);
        adapters_->attach(action_mlp_.down, "suffix.action_time_mlp.down", c, c);
      }
      adapters_->register_params(store_);
    }
    store_.finalize();
    set_backbone_trainable(false);
    const Index tp = cfg_.prefix_tokens(), ts = cfg_.suffix_tokens();
    std::vector<int> ar(static_cast<std::size_t>(tp + ts), 0);
    ar[static_cast<std::size_t>(tp)] = 1;      // state token
    ar[static_cast<std::size_t>(tp + 1)] = 1;  // first action token
    dec_mask_ = make_prefix_lm_mask(ar).bottomRows(ts);
  }

  void attach_transformer(TransformerParams<S>& t, const std::string& name) {
    const Index c = cfg_.width, hdn = cfg_.mlp_hidden;
    const bool gated = cfg_.block().mlp_config().gated();
    for (std::size_t l = 0; l < t.blocks.size(); ++l) {
      BlockParams<S>& b = t.blocks[l];
      const std::string p = detail::cat(name, ".blocks.", l);
      if (cfg_.adapt_attention) {
        adapters_->attach(b.attn.q, p + ".attn.q", c, c);
        adapters_->attach(b.attn.k, p + ".attn.k", c, c);
        adapters_->attach(b.attn.v, p + ".attn.v", c, c);
        adapters_->attach(b.attn.o, p + ".attn.o", c, c);
      }
      if (cfg_.adapt_mlp) {
        adapters_->attach(b.mlp.up, p + ".mlp.up", c, hdn);
        if (gated) adapters_->attach(b.mlp.gate, p + ".mlp.gate", c, hdn);
        adapters_->attach(b.mlp.down, p + ".mlp.down", hdn, c);
      }
    }
  }

  // The backbone is one parameter group: it is unfrozen when any part trains, and a part's
  // linears and norms that do not train compute no weight gradient, so AdamW leaves them as they
  // are (zero gradient, zero moments, no weight decay on the group).
  void set_trainable(bool prefix, bool decoder) {
    ParamGroupOptions o = store_.group(kBackbone).options;
    LVLA_CHECK(prefix || !decoder || o.weight_decay == 0.0, "VlaPolicy::set_decoder_trainable: the backbone group has ",
               "weight decay ", o.weight_decay, ", which would shrink the frozen prefix encoder too; set it to 0");
    o.frozen = !(prefix || decoder);
    store_.add_group(kBackbone, o);
    backbone_trainable_ = prefix;
    decoder_trainable_ = decoder;
    patch_embed_.trainable = prefix && patch_embed_.adapter == nullptr;
    for (Linear<S>* l : decoder_linears()) l->trainable = decoder && l->adapter == nullptr;
    transformer_set_trainable(prefix_, prefix);
    transformer_set_trainable(decoder_, decoder);
    if ((prefix || decoder) && adapters_) {
      // an adapted linear's W0 stays frozen (AdaptedLinear's contract)
      for (Index i = 0; i < adapters_->size(); ++i) adapters_->layer(i).base().trainable = false;
    }
  }

  // the action expert's linears outside the decoder's blocks
  std::vector<Linear<S>*> decoder_linears() {
    return {&state_proj_, &action_in_, &action_mlp_.up, &action_mlp_.down, &action_out_};
  }

  void init_backbone(Rng& rng) {
    linear_init(patch_embed_.w, rng);
    rng.fill_normal(patch_pos_, 0.02);
    embedding_init(tok_emb_, rng, 1.0);
    transformer_init(prefix_cfg_, prefix_, rng);
    linear_init(state_proj_.w, rng);
    linear_init(action_in_.w, rng);
    mlp_init(mlp_cfg_, action_mlp_, rng);
    transformer_init(decoder_cfg_, decoder_, rng);
    linear_init(action_out_.w, rng);
  }

  static void check_generators(const char* who, const std::vector<Rng*>& rngs, Index b) {
    LVLA_CHECK(static_cast<Index>(rngs.size()) == b, who, ": ", rngs.size(), " generators for ", b,
               " observations (one each)");
    for (std::size_t i = 0; i < rngs.size(); ++i) LVLA_CHECK(rngs[i] != nullptr, who, ": generator ", i, " is null");
  }

  AdapterContext<S> context_actx(PolicyWorkspace<S>& ws, Index batch, bool with_replay) const {
    AdapterContext<S> a;
    a.context = &ws.context;
    a.replay = with_replay ? &ws.replay : nullptr;
    (void)batch;
    return a;
  }

  // Assembles h_pre (B*T_pre, C), key validity, contexts and the replay mask of a batch, running
  // the prefix encoder on the raw samples (all B rows when the prefix is adapted, so the gate's
  // per-sample rows line up; replay rows of that pass are discarded).
  void prepare_prefix(const std::vector<PolicySample<S>>& batch, PolicyWorkspace<S>& ws) const;

  // Runs the suffix encoder and decoder on ws.x_t, ws.times, ws.state_n against ws.mem.
  void decode(PolicyWorkspace<S>& ws, bool state_changed) const {
    const Index b = ws.batch, h = cfg_.horizon, c = cfg_.width, ts = cfg_.suffix_tokens();
    AdapterContext<S>& actx = ws.actx_dec;
    AdapterContext<S> none;
    if (state_changed || ws.state_tok.rows() != b) {
      ensure_shape(ws.state_tok, b, c);
      linear_forward(state_proj_, ws.state_n, ws.state_tok, ws.c_state, none, ws.gemm);
    }
    ensure_shape(ws.act_tok, b * h, c);
    linear_forward(action_in_, ws.x_t, ws.act_tok, ws.c_ain, none, ws.gemm);
    ensure_shape(ws.temb, b, c);
    time_embedding<S>(ws.times, ws.temb);
    ensure_shape(ws.cat, b * h, 2 * c);
    for (Index i = 0; i < b; ++i)
      for (Index k = 0; k < h; ++k) {
        ws.cat.row(i * h + k).head(c) = ws.act_tok.row(i * h + k);
        ws.cat.row(i * h + k).tail(c) = ws.temb.row(i);
      }
    ensure_shape(ws.act_emb, b * h, c);
    mlp_forward(mlp_cfg_, action_mlp_, ws.cat, ws.act_emb, ws.c_mlp, actx, ws.gemm);
    ensure_shape(ws.suffix, b * ts, c);
    for (Index i = 0; i < b; ++i) {
      ws.suffix.row(i * ts) = ws.state_tok.row(i);
      ws.suffix.middleRows(i * ts + 1, h) = ws.act_emb.middleRows(i * h, h);
    }
    ensure_shape(ws.dec_out, b * ts, c);
    transformer_forward(decoder_cfg_, decoder_, ws.suffix, b, &ws.mem, &dec_mask_, &ws.key_valid, ws.dec_out,
                        ws.dec_cache, actx, ws.gemm);
    ensure_shape(ws.act_rows, b * h, c);
    for (Index i = 0; i < b; ++i) ws.act_rows.middleRows(i * h, h) = ws.dec_out.middleRows(i * ts + 1, h);
    ensure_shape(ws.v, b * h, cfg_.action_dim);
    linear_forward(action_out_, ws.act_rows, ws.v, ws.c_aout, actx, ws.gemm);
  }

  void backward_prefix(PolicyWorkspace<S>& ws) const;

  PolicyConfig cfg_;
  WordTokenizer tokenizer_;
  NoiseScheduler<S> scheduler_;
  Normalizer state_norm_, action_norm_;
  ParamStore<S> store_;
  TransformerConfig prefix_cfg_, decoder_cfg_;
  MlpConfig mlp_cfg_;
  Linear<S> patch_embed_;
  MatMap<S> patch_pos_{nullptr, 0, 0};  // (image tokens, C)
  mutable MatMap<S> dpatch_pos_{nullptr, 0, 0};  // gradient views into the store (see Linear::dw)
  double temperature_ = 1.0;  // scale of act()'s initial noise
  bool merged_sampling_ = false;  // begin_sampling merges the decoder's adapters (set_merged_sampling)
  EmbeddingParams<S> tok_emb_;
  mutable EmbeddingParams<S> dtok_emb_;  // gradient views into the store
  TransformerParams<S> prefix_;
  Linear<S> state_proj_, action_in_, action_out_;
  MlpParams<S> action_mlp_;
  TransformerParams<S> decoder_;
  std::unique_ptr<AdapterSet<S>> adapters_;
  Mask dec_mask_;
  bool backbone_trainable_ = false;  // the prefix encoder trains (and the action expert with it)
  bool decoder_trainable_ = false;   // the action expert trains
};

}  // namespace lvla

// The definitions of the prefix encoder and of the checkpoints.
#include "lvla/policy/prefix_encoder.hpp"
#include "lvla/policy/checkpoint.hpp"
#include "lvla/policy/sampling.hpp"
