// The shared gate of dual-timescale LoRA (paper eq. 5): alpha_l(c) = sigmoid(w_l . phi(c) + b_l)
// for every adapted layer l and every sample's context c (eq. 5's c = Pool(stopgrad(E_pre)),
// the pooled frozen prefix features, given per sample). phi(c) = tanh(W_phi c~ + b_phi) is one
// lightweight projection shared by all layers, on the context c~ standardised by a fixed
// centering and scaling when one is set (set_context_normalization; c~ = c otherwise);
// (w_l, b_l) are per layer. The bank computes every layer's alpha once per batch, collects dL/dalpha from all layers during backward and then
// backpropagates once into its parameters. It sends no gradient to c and mixes no pathways.
//
// Why phi is shared: every layer sees the same context c, so one (B, Dc) x (Dc, d_phi) product
// serves all L layers (per-layer projections would cost L of them per batch and L * Dc * d_phi
// parameters); the projection then learns from the gradients of every layer at once, which
// matters with the few replay samples per batch; and per-layer (w_l, b_l) still lets each
// layer choose its own alpha.
#pragma once

#include <algorithm>
#include <cmath>
#include <string>

#include "lvla/core/gemm.hpp"
#include "lvla/core/param_store.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief Shape and initialisation of the shared gate.
struct GateConfig {
  Index context_dim = 0;       ///< Dc, width of the pooled frozen prefix features
  Index projection_dim = 32;   ///< d_phi, width of the shared projection phi
  Index layers = 0;            ///< L, number of gated layers (one alpha each)
  /// alpha of every layer and sample at initialisation: w_l = 0 and b_l = logit(initial_alpha),
  /// so a fresh gate is context-independent and mixes the pathways by this value.
  double initial_alpha = 0.5;

  void validate(const char* who) const {
    LVLA_CHECK(context_dim > 0, who, ": gate context_dim must be > 0, got ", context_dim);
    LVLA_CHECK(projection_dim > 0, who, ": gate projection_dim must be > 0, got ", projection_dim);
    LVLA_CHECK(layers > 0, who, ": gate layers must be > 0, got ", layers);
    LVLA_CHECK(initial_alpha > 0.0 && initial_alpha < 1.0, who,
               ": gate initial_alpha must be in (0, 1), got ", initial_alpha);
  }
};

/// \brief Parameters of the gate (views into a parameter store).
template <class S>
struct GateParams {
  MatMap<S> phi_weight{nullptr, 0, 0};  // (d_phi, Dc)  W_phi
  VecMap<S> phi_bias{nullptr, 0};       // (d_phi)      b_phi
  MatMap<S> weight{nullptr, 0, 0};      // (L, d_phi)   rows w_l (paper W_g^l)
  VecMap<S> bias{nullptr, 0};           // (L)          b_l (paper b_g^l)
};

/// \brief The gate of all dual-LoRA layers of a model, with its per-batch state.
///
/// Use: register_params, finalize the store, init; then per batch forward(context) before the
/// model's forward, the model's backward (each DualLoraAdapter adds its dL/dalpha here), then
/// backward(). The parameters are shared by current and replay samples. One thread at a time.
template <class S>
class GateBank {
 public:
  explicit GateBank(const GateConfig& cfg) : cfg_(cfg) { cfg_.validate("GateBank"); }
  GateBank(const GateBank&) = delete;
  GateBank& operator=(const GateBank&) = delete;

  /// \brief Registers `<name>.phi.weight` (d_phi, Dc), `<name>.phi.bias` (d_phi),
  /// `<name>.weight` (L, d_phi) and `<name>.bias` (L) in `group`.
  void register_params(ParamStore<S>& store, const std::string& group = "gate",
                       const std::string& name = "lora_gate") {
    store.add(group, name + ".phi.weight", cfg_.projection_dim, cfg_.context_dim, &p_.phi_weight,
              &dp_.phi_weight);
    store.add(group, name + ".phi.bias", cfg_.projection_dim, &p_.phi_bias, &dp_.phi_bias);
    store.add(group, name + ".weight", cfg_.layers, cfg_.projection_dim, &p_.weight, &dp_.weight);
    store.add(group, name + ".bias", cfg_.layers, &p_.bias, &dp_.bias);
  }

  /// \brief W_phi, b_phi ~ U(-1/sqrt(Dc), 1/sqrt(Dc)) (PyTorch's linear default); w_l = 0,
  /// b_l = logit(initial_alpha).
  void init(Rng& rng) {
    check_bound("GateBank::init");
    const double bound = 1.0 / std::sqrt(static_cast<double>(cfg_.context_dim));
    rng.fill_uniform(p_.phi_weight, -bound, bound);
    rng.fill_uniform(p_.phi_bias, -bound, bound);
    p_.weight.setZero();
    const double a = cfg_.initial_alpha;
    p_.bias.setConstant(static_cast<S>(std::log(a / (1.0 - a))));
  }

  /// \brief Sets the fixed standardisation the gate applies to every context before phi:
  /// c~ = (c - center) / sqrt(mean_j (c_j - center_j)^2 + spread^2), per sample. Pooled prefix
  /// features share a large common component (all observations of one robot and table look
  /// alike), so raw contexts are nearly parallel: a projection trained on them grows along that
  /// shared direction until tanh saturates and every sample gets the same alpha. Centering
  /// removes the shared part; dividing by the sample's own RMS keeps contexts far from the
  /// center (later tasks, of unknown spread) at unit RMS, and `spread` (the typical RMS of
  /// contexts near the center) keeps those near it from being blown up. Every c~ has RMS < 1.
  /// Not trained; saved with the policy.
  void set_context_normalization(const Vec<S>& center, S spread) {
    check_cols("GateBank::set_context_normalization: center", center.size(), cfg_.context_dim);
    LVLA_CHECK(std::isfinite(static_cast<double>(spread)) && spread > S(0),
               "GateBank::set_context_normalization: spread must be finite and > 0, got ", spread);
    LVLA_CHECK(center.allFinite(), "GateBank::set_context_normalization: center must be finite");
    center_ = center;
    spread_ = spread;
  }

  /// \brief Fits the standardisation to sample contexts (N, Dc), e.g. the first task's:
  /// center = their mean, spread = RMS of the centred values (over samples and features).
  void fit_context_normalization(const CRef<S>& contexts) {
    LVLA_CHECK(contexts.rows() > 0, "GateBank::fit_context_normalization: no contexts given");
    check_cols("GateBank::fit_context_normalization: contexts (N, Dc)", contexts.cols(), cfg_.context_dim);
    LVLA_CHECK(contexts.allFinite(), "GateBank::fit_context_normalization: contexts must be finite");
    const Vec<S> center = contexts.colwise().mean().transpose();
    const double ms = (contexts.rowwise() - center.transpose()).squaredNorm() /
                      static_cast<double>(contexts.size());
    set_context_normalization(center, static_cast<S>(std::max(std::sqrt(ms), 1e-6)));
  }

  /// \brief Drops the standardisation (raw contexts, as a gate that was never fitted).
  void clear_context_normalization() {
    center_.resize(0);
    spread_ = S(1);
  }

  bool context_normalized() const { return center_.size() > 0; }
  const Vec<S>& context_center() const { return center_; }
  S context_spread() const { return spread_; }

  /// \brief The standardised contexts c~ (B, Dc) of contexts (B, Dc) into `out` (a copy when
  /// none is set; no allocation once `out` has the shape).
  void standardize_context(const CRef<S>& context, Mat<S>& out) const {
    check_cols("GateBank::standardize_context: context (B, Dc)", context.cols(), cfg_.context_dim);
    ensure_shape(out, context.rows(), context.cols());
    out = context;
    if (!context_normalized()) return;
    out.rowwise() -= center_.transpose();
    const S s2 = spread_ * spread_, dc = static_cast<S>(cfg_.context_dim);
    for (Index b = 0; b < out.rows(); ++b) out.row(b) /= std::sqrt(out.row(b).squaredNorm() / dc + s2);
  }

  /// \brief Computes alpha (B, L) for a batch of contexts (B, Dc) and clears dL/dalpha.
  /// Throws if the previous batch's backward added a dL/dalpha that backward() never
  /// backpropagated: skipping it would leave the gate untrained without any sign.
  void forward(const CRef<S>& context) {
    check_bound("GateBank::forward");
    LVLA_CHECK(!pending_, "GateBank::forward: the previous batch's dL/dalpha was never backpropagated into the gate; "
               "call AdapterSet::backward_end() (GateBank::backward()) after every backward of the model, "
               "otherwise the gate never learns");
    LVLA_CHECK(context.rows() > 0, "GateBank::forward: context must have at least one row (sample)");
    check_cols("GateBank::forward: context (B, Dc)", context.cols(), cfg_.context_dim);
    const Index b = context.rows();
    standardize_context(context, context_);  // detached: backward reads it, never differentiates it
    ensure_shape(h_, b, cfg_.projection_dim);
    ensure_shape(alpha_, b, cfg_.layers);
    ensure_shape(dalpha_, b, cfg_.layers);
    gemm(false, true, S(1), context_, p_.phi_weight, S(0), h_, ws_);  // h = tanh(c W_phi^T + b_phi)
    h_.rowwise() += p_.phi_bias.transpose();
    h_ = h_.array().tanh().matrix();
    gemm(false, true, S(1), h_, p_.weight, S(0), alpha_, ws_);  // alpha = sigmoid(h W^T + b)
    alpha_.rowwise() += p_.bias.transpose();
    alpha_ = (S(1) / (S(1) + (-alpha_.array()).exp())).matrix();
    dalpha_.setZero();
    forwarded_ = true;
  }

  /// \brief Adds dL/dalpha of one layer, (B), for the batch of the last forward (what each
  /// DualLoraAdapter::backward does); backward() must follow before the next forward.
  template <class Derived>
  void add_dalpha(Index layer, const Eigen::MatrixBase<Derived>& d) {
    LVLA_CHECK(forwarded_, "GateBank::add_dalpha: call forward() first");
    LVLA_CHECK(layer >= 0 && layer < cfg_.layers, "GateBank::add_dalpha: layer must be in [0, ", cfg_.layers,
               "), got ", layer);
    check_cols("GateBank::add_dalpha: dL/dalpha rows", d.rows(), alpha_.rows());
    dalpha_.col(layer) += d;
    pending_ = true;
  }
  /// \brief Whether a dL/dalpha was added since the last backward().
  bool backward_pending() const { return pending_; }

  /// \brief Backpropagates the dL/dalpha collected since forward into the gate's gradients.
  void backward() {
    LVLA_CHECK(forwarded_, "GateBank::backward: call forward() first");
    const Index b = alpha_.rows();
    // forward: alpha = sigmoid(z), z = h W^T + b, h = tanh(c W_phi^T + b_phi)
    ensure_shape(dz_, b, cfg_.layers);
    dz_ = (dalpha_.array() * alpha_.array() * (S(1) - alpha_.array())).matrix();
    gemm(true, false, S(1), dz_, h_, S(1), dp_.weight, ws_);  // dW += dz^T h
    dp_.bias.noalias() += dz_.colwise().sum().transpose();
    ensure_shape(dh_, b, cfg_.projection_dim);
    gemm(false, false, S(1), dz_, p_.weight, S(0), dh_, ws_);  // dh = dz W
    dh_ = (dh_.array() * (S(1) - h_.array().square())).matrix();  // d(pre-tanh)
    gemm(true, false, S(1), dh_, context_, S(1), dp_.phi_weight, ws_);  // dW_phi += dpre^T c
    dp_.phi_bias.noalias() += dh_.colwise().sum().transpose();
    pending_ = false;
  }

  const GateConfig& config() const { return cfg_; }
  Index layers() const { return cfg_.layers; }
  /// \brief Samples of the last forward (0 before the first).
  Index samples() const { return forwarded_ ? alpha_.rows() : 0; }
  /// \brief alpha of the last forward, (B, L).
  const Mat<S>& alpha() const { return alpha_; }
  /// \brief dL/dalpha collected since the last forward, (B, L). Writing through it counts as
  /// a pending backward, as add_dalpha does.
  Mat<S>& dalpha() {
    pending_ = true;
    return dalpha_;
  }
  const Mat<S>& dalpha() const { return dalpha_; }
  GateParams<S>& params() { return p_; }
  GateParams<S>& grads() { return dp_; }

 private:
  void check_bound(const char* fn) const {
    LVLA_CHECK(p_.phi_weight.data() != nullptr, fn,
               ": gate parameters are not bound (register_params and finalize the store)");
  }

  GateConfig cfg_;
  GateParams<S> p_, dp_;  // values and gradient views
  Mat<S> context_;        // (B, Dc) copy of the detached (standardised) context
  Vec<S> center_;         // (Dc) standardisation center, empty when none
  S spread_ = S(1);       // standardisation spread
  Mat<S> h_;              // (B, d_phi) phi(c)
  Mat<S> alpha_;          // (B, L)
  Mat<S> dalpha_;         // (B, L)
  Mat<S> dz_, dh_;        // (B, L), (B, d_phi) scratch
  GemmWorkspace<S> ws_;
  bool forwarded_ = false;
  bool pending_ = false;  // a dL/dalpha was added since the last backward()
};

}  // namespace lvla
