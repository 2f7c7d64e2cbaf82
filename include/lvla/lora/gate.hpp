// The shared gate of dual-timescale LoRA (paper eq. 5): alpha_l(c) = sigmoid(w_l . phi(c) + b_l)
// for every adapted layer l and every sample's context c (eq. 5's c = Pool(stopgrad(E_pre)),
// the pooled frozen prefix features, given per sample). phi(c) = tanh(W_phi c~ + b_phi) is one
// lightweight projection shared by all layers, on the context c~ standardised by a fixed
// centering and scaling when one is set (set_context_normalization; c~ = c otherwise);
// (w_l, b_l) are per layer. The bank computes every layer's alpha once per batch into a GateCache,
// the layers add dL/dalpha into that cache during backward, and the bank then backpropagates once
// into its parameters. It sends no gradient to c and mixes no pathways.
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
#include <utility>

#include "lvla/core/lanes.hpp"
#include "lvla/core/gemm.hpp"
#include "lvla/core/param_store.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/core/tensor.hpp"
#include "lvla/nn/linear.hpp"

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

/// \brief What GateBank::forward computes for one batch and keeps for its backward. It lives in
/// the caller's workspace (AdapterSetCache), so the gate itself holds no per-batch state.
template <class S>
struct GateCache {
  AdapterBatch<S> out;  // alpha (B, L) in values; dL/dalpha (B, L) in grad, added by the layers
  Mat<S> context;       // (B, Dc) copy of the detached (standardised) context
  Mat<S> h;             // (B, d_phi) phi(c)
  Mat<S> dz, dh;        // (B, L), (B, d_phi) backward scratch
  GemmWorkspace<S> ws;
};

/// \brief The gate of all dual-LoRA layers of a model: its parameters and context
/// standardisation, no per-batch state.
///
/// Use: register_params, finalize the store, init; then per batch forward(context, cache)
/// before the model's forward, the model's backward (each DualLoraAdapter adds its dL/dalpha
/// into cache.out.grad), then backward(cache). The parameters are shared by current and replay
/// samples. forward is const and may run on several caches at once; backward adds into the
/// store's gradients, one thread at a time.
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

  /// \brief Computes alpha (B, L) for a batch of contexts (B, Dc) into cache.out.values and
  /// clears dL/dalpha (cache.out.grad). Throws if the cache still holds a dL/dalpha that
  /// backward() never backpropagated: skipping it would leave the gate untrained without any sign.
  void forward(const CRef<S>& context, GateCache<S>& cache) const {
    check_bound("GateBank::forward");
    LVLA_CHECK(!cache.out.pending, "GateBank::forward: the previous batch's dL/dalpha was never backpropagated into the gate; "
               "call AdapterSet::backward_end() (GateBank::backward()) after every backward of the model, "
               "otherwise the gate never learns");
    LVLA_CHECK(context.rows() > 0, "GateBank::forward: context must have at least one row (sample)");
    check_cols("GateBank::forward: context (B, Dc)", context.cols(), cfg_.context_dim);
    const Index b = context.rows();
    Mat<S>& alpha = cache.out.values;
    standardize_context(context, cache.context);  // detached: backward reads it, never differentiates it
    ensure_shape(cache.h, b, cfg_.projection_dim);
    ensure_shape(alpha, b, cfg_.layers);
    ensure_shape(cache.out.grad, b, cfg_.layers);
    gemm(false, true, S(1), cache.context, p_.phi_weight, S(0), cache.h, cache.ws);  // h = tanh(c W_phi^T + b_phi)
    cache.h.rowwise() += p_.phi_bias.transpose();
    // element-wise row by row through detail::lanes_*: a sample's alpha does not depend on the batch
    detail::lanes_rows<S>(cache.h, [](const detail::LaneBlock<S>& v) -> detail::LaneBlock<S> { return v.tanh(); });
    gemm(false, true, S(1), cache.h, p_.weight, S(0), alpha, cache.ws);  // alpha = sigmoid(h W^T + b)
    alpha.rowwise() += p_.bias.transpose();
    detail::lanes_rows<S>(alpha, [](const detail::LaneBlock<S>& v) -> detail::LaneBlock<S> { return S(1) / (S(1) + (-v).exp()); });
    cache.out.grad.setZero();
  }

  /// \brief alpha (B, L) of contexts (B, Dc), for evaluation and diagnostics (no backward).
  Mat<S> alpha(const CRef<S>& context) const {
    GateCache<S> cache;
    forward(context, cache);
    return std::move(cache.out.values);
  }

  /// \brief Backpropagates the dL/dalpha the layers collected in cache.out.grad since
  /// forward into the gate's gradients, and marks it consumed.
  void backward(GateCache<S>& cache) {
    const Index b = cache.out.samples();
    LVLA_CHECK(b > 0 && cache.h.rows() == b, "GateBank::backward: the cache holds no forward (call forward() first)");
    check_shape("GateBank::backward: dL/dalpha", cache.out.grad.rows(), cache.out.grad.cols(), b, cfg_.layers);
    const Mat<S>& alpha = cache.out.values;
    // forward: alpha = sigmoid(z), z = h W^T + b, h = tanh(c W_phi^T + b_phi)
    ensure_shape(cache.dz, b, cfg_.layers);
    cache.dz = (cache.out.grad.array() * alpha.array() * (S(1) - alpha.array())).matrix();
    gemm(true, false, S(1), cache.dz, cache.h, S(1), dp_.weight, cache.ws);  // dW += dz^T h
    dp_.bias.noalias() += cache.dz.colwise().sum().transpose();
    ensure_shape(cache.dh, b, cfg_.projection_dim);
    gemm(false, false, S(1), cache.dz, p_.weight, S(0), cache.dh, cache.ws);  // dh = dz W
    cache.dh = (cache.dh.array() * (S(1) - cache.h.array().square())).matrix();  // d(pre-tanh)
    gemm(true, false, S(1), cache.dh, cache.context, S(1), dp_.phi_weight, cache.ws);  // dW_phi += dpre^T c
    dp_.phi_bias.noalias() += cache.dh.colwise().sum().transpose();
    cache.out.pending = false;
  }

  const GateConfig& config() const { return cfg_; }
  Index layers() const { return cfg_.layers; }
  GateParams<S>& params() { return p_; }
  GateParams<S>& grads() { return dp_; }

 private:
  void check_bound(const char* fn) const {
    LVLA_CHECK(p_.phi_weight.data() != nullptr, fn,
               ": gate parameters are not bound (register_params and finalize the store)");
  }

  GateConfig cfg_;
  GateParams<S> p_, dp_;  // values and gradient views
  Vec<S> center_;         // (Dc) standardisation center, empty when none
  S spread_ = S(1);       // standardisation spread
};

}  // namespace lvla
