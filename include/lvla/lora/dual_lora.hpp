// Dual-timescale LoRA on a frozen linear (paper eqs. 2, 4 and 6): a short-term pathway
// (A_sh, B_sh) and a long-term pathway (A_lg, B_lg) mixed in weight space by the per-sample
// gate value alpha of this layer, W_hat(c) = W0 + g ((1 - alpha) B_sh A_sh + alpha B_lg A_lg) in
// our (out, in) convention, computed as one rank-2r pass (detail::mixture_forward) with no
// per-sample weight; the materialising version is kept as dual_lora_forward_ref. Backward routes
// parameter gradients by the replay mask (eq. 4): short-term from current samples only, long-term
// from replay samples only, dL/dalpha and dL/dx from all. The gate itself lives in gate.hpp.
#pragma once

#include <string>
#include <vector>

#include "lvla/lora/gate.hpp"
#include "lvla/lora/mixture.hpp"

namespace lvla {

/// \brief The short- and long-term pathways of one gated layer, riding on a frozen Linear.
///
/// alpha for sample b is ctx.batch->values(b, layer): AdapterSet::forward_begin runs the gate on
/// the batch's context into the caller's cache before the model's forward, the backward adds
/// dL/dalpha into ctx.batch->grad, and AdapterSet::backward_end backpropagates it. The rows of x
/// are the B samples of the context in order, each with the same number of rows (x of the
/// attention memory path works too). Replay mask (AdapterContext::replay, 1 = replay): the
/// short-term pathway learns only from rows of samples with 0, the long-term only from rows with
/// 1, the gate and dL/dx from all. Without a mask (nullptr) both pathways learn from all rows.
/// Hold by unique_ptr once registered. forward_add may run on several threads at once (each with
/// its own context and caches); backward one thread at a time (its scratch lives inside).
template <class S>
class DualLoraAdapter final : public LinearAdapter<S> {
 public:
  /// \brief Both pathways share `cfg` (rank, scale, init); `layer` indexes the columns of the
  /// gate's alpha (B, layers).
  DualLoraAdapter(Index in, Index out, const LoraConfig& cfg, Index layers, Index layer)
      : cfg_(cfg), in_(in), out_(out), layers_(layers), layer_(layer) {
    cfg_.validate("DualLoraAdapter", in, out);
    LVLA_CHECK(layers > 0, "DualLoraAdapter: the gate must have at least one layer, got ", layers);
    LVLA_CHECK(layer >= 0 && layer < layers, "DualLoraAdapter: layer must be in [0, ",
               layers, ") of the gate, got ", layer);
    using detail::RowFilter;
    paths_ = {detail::LoraPath<S>{&sh_, &dsh_, RowFilter::Current},
              detail::LoraPath<S>{&lg_, &dlg_, RowFilter::Replay}};
  }
  DualLoraAdapter(const DualLoraAdapter&) = delete;
  DualLoraAdapter& operator=(const DualLoraAdapter&) = delete;

  /// \brief Registers `<module>.lora_A_short.weight` (r, in), `<module>.lora_B_short.weight`
  /// (out, r) in `short_group` and `<module>.lora_A_long.weight`, `<module>.lora_B_long.weight`
  /// in `long_group`.
  void register_params(ParamStore<S>& store, const std::string& short_group,
                       const std::string& long_group, const std::string& module) {
    lora_register(store, short_group, module + ".lora_A_short.weight",
                  module + ".lora_B_short.weight", in_, out_, cfg_.rank, sh_, &dsh_);
    lora_register(store, long_group, module + ".lora_A_long.weight",
                  module + ".lora_B_long.weight", in_, out_, cfg_.rank, lg_, &dlg_);
  }
  /// \brief PEFT initialisation of both pathways (A random, B = 0).
  void init(Rng& rng) {
    lora_init(sh_, cfg_.init, rng);
    lora_init(lg_, cfg_.init, rng);
  }

  const LoraConfig& config() const { return cfg_; }
  Index in() const { return in_; }
  Index out() const { return out_; }
  Index layer() const { return layer_; }
  S scale() const { return static_cast<S>(cfg_.scale()); }
  LoraParams<S>& short_term() { return sh_; }
  LoraParams<S>& long_term() { return lg_; }
  const LoraParams<S>& short_term() const { return sh_; }
  const LoraParams<S>& long_term() const { return lg_; }
  LoraParams<S>& short_term_grads() { return dsh_; }
  LoraParams<S>& long_term_grads() { return dlg_; }

  /// y += g ((1 - alpha_b) (x A_sh^T) B_sh^T + alpha_b (x A_lg^T) B_lg^T) per sample b.
  /// cache.act = [u_sh u_lg | v_sh v_lg] (N, 4r), cache.gate = (1 - alpha, alpha) (B, 2).
  void forward_add(const CRef<S>& x, MRef<S> y, const AdapterContext<S>& ctx,
                   LinearAdapterCache<S>& cache, GemmWorkspace<S>& ws) const override {
    check_call("DualLoraAdapter::forward_add", x, ctx);
    check_shape("DualLoraAdapter::forward_add: y", y.rows(), y.cols(), x.rows(), out_);
    const Mat<S>& alpha = ctx.batch->values;  // (B, L)
    ensure_shape(cache.gate, alpha.rows(), 2);
    cache.gate.col(0) = (S(1) - alpha.col(layer_).array()).matrix();
    cache.gate.col(1) = alpha.col(layer_);
    detail::mixture_forward(paths_, cfg_.rank, scale(), cache.gate, x, y, cache.act, ws);
  }

  /// Per sample b: W0 + g ((1 - alpha_b) B_sh A_sh + alpha_b B_lg A_lg) (eq. 2), alpha from
  /// ctx.batch (AdapterSet::forward_begin).
  bool merged_weights(const Mat<S>& w0, const AdapterContext<S>& ctx, std::vector<Mat<S>>& w,
                      GemmWorkspace<S>& ws) const override {
    LVLA_CHECK(sh_.a.data() != nullptr && lg_.a.data() != nullptr,
               "DualLoraAdapter::merged_weights: parameters are not bound (finalize the parameter store)");
    LVLA_CHECK(ctx.batch != nullptr && ctx.batch->samples() > 0 && ctx.batch->values.cols() == layers_,
               "DualLoraAdapter::merged_weights: the context carries no gate values for this batch (call "
               "AdapterSet::forward_begin(ctx, cache) first)");
    check_shape("DualLoraAdapter::merged_weights: W0", w0.rows(), w0.cols(), out_, in_);
    const Index b = ctx.batch->samples();
    w.resize(static_cast<std::size_t>(b));
    for (Index i = 0; i < b; ++i) {
      const S alpha = ctx.batch->values(i, layer_);
      Mat<S>& wi = w[static_cast<std::size_t>(i)];
      wi = w0;
      gemm(false, false, scale() * (S(1) - alpha), sh_.b, sh_.a, S(1), wi, ws);
      gemm(false, false, scale() * alpha, lg_.b, lg_.a, S(1), wi, ws);
    }
    return true;
  }

  /// Adds dL/dx into *dx, routed pathway gradients into the gradient views and dL/dalpha into
  /// ctx.batch->grad (AdapterSet::backward_end must follow).
  void backward(const CRef<S>& x, const CRef<S>& dy, Mat<S>* dx, const AdapterContext<S>& ctx,
                const LinearAdapterCache<S>& cache, GemmWorkspace<S>& ws) const override {
    check_call("DualLoraAdapter::backward", x, ctx);
    check_shape("DualLoraAdapter::backward: dy", dy.rows(), dy.cols(), x.rows(), out_);
    LVLA_CHECK(cache.gate.rows() == ctx.batch->samples() && cache.gate.cols() == 2,
               "DualLoraAdapter::backward: the cache does not come from forward_add on this batch");
    if (dx) check_shape("DualLoraAdapter::backward: dx", dx->rows(), dx->cols(), x.rows(), in_);
    detail::mixture_backward(paths_, cfg_.rank, scale(), cache.gate, ctx.replay, x, cache.act, dy,
                             dx, dweights_, dv_, ws);
    // w = (1 - alpha, alpha): dL/dalpha = dL/dw_lg - dL/dw_sh
    ctx.batch->grad.col(layer_) += dweights_.col(1) - dweights_.col(0);
    ctx.batch->pending = true;
  }

 private:
  void check_call(const char* fn, const CRef<S>& x, const AdapterContext<S>& ctx) const {
    LVLA_CHECK(sh_.a.data() != nullptr && lg_.a.data() != nullptr, fn,
               ": parameters are not bound (finalize the parameter store)");
    LVLA_CHECK(x.cols() == in_, fn, ": x has ", x.cols(), " features, the layer expects ", in_);
    LVLA_CHECK(ctx.batch != nullptr && ctx.batch->samples() > 0, fn,
               ": the context carries no gate values for this batch (call AdapterSet::forward_begin(ctx, cache) first)");
    const Index b = ctx.batch->samples();
    LVLA_CHECK(ctx.batch->values.cols() == layers_ && ctx.batch->grad.rows() == b &&
                   ctx.batch->grad.cols() == layers_, fn, ": the context's per-batch values are (", b, ", ",
               ctx.batch->values.cols(), "), this layer's gate has ", layers_, " layers (another adapter set's cache?)");
    if (ctx.context)
      LVLA_CHECK(ctx.context->rows() == b, fn, ": the context has ", ctx.context->rows(),
                 " samples but the gate was run on ", b, " (call AdapterSet::forward_begin on this batch)");
    detail::mixture_rows_per_sample(fn, x.rows(), b);
    detail::mixture_check_mask(fn, ctx.replay, b);
  }


  LoraConfig cfg_;
  Index in_, out_;
  Index layers_;  // L, columns of the gate's alpha
  Index layer_;
  LoraParams<S> sh_, dsh_;  // short-term values and gradient views
  LoraParams<S> lg_, dlg_;  // long-term values and gradient views
  std::vector<detail::LoraPath<S>> paths_;  // (short-term, long-term), built once
  mutable Mat<S> dweights_;  // (B, 2) scratch
  mutable Mat<S> dv_;        // (N, 2r) scratch
};

/// \brief The materialised update of sample b: g ((1 - alpha) B_sh A_sh + alpha B_lg A_lg)
/// (out, in), the paper's Delta W_hat scaled by gamma.
template <class S>
Mat<S> dual_lora_delta_ref(const DualLoraAdapter<S>& ad, S alpha) {
  const Mat<S> sh = lora_delta_ref(ad.short_term(), ad.scale());  // (out, in)
  const Mat<S> lg = lora_delta_ref(ad.long_term(), ad.scale());   // (out, in)
  return (S(1) - alpha) * sh + alpha * lg;
}

/// \brief The slow reference of a whole gated layer: per sample b, materialise
/// W_hat_b = W0 + dual_lora_delta_ref(alpha_b) and compute y_b = x_b W_hat_b^T + bias.
/// \param x (N, in)  \param alpha (B) the layer's gate values  \param y (N, out), overwritten
template <class S>
void dual_lora_forward_ref(const LinearParams<S>& base, const DualLoraAdapter<S>& ad,
                           const CRef<S>& x, const CVecRef<S>& alpha, MRef<S> y) {
  check_cols("dual_lora_forward_ref: x", x.cols(), base.in());
  check_shape("dual_lora_forward_ref: y", y.rows(), y.cols(), x.rows(), base.out());
  const Index samples = alpha.size();
  const Index t = detail::mixture_rows_per_sample("dual_lora_forward_ref", x.rows(), samples);
  Mat<S> w_hat(base.out(), base.in());  // (out, in)
  for (Index b = 0; b < samples; ++b) {
    w_hat = base.weight + dual_lora_delta_ref(ad, alpha(b));
    y.middleRows(b * t, t).noalias() = x.middleRows(b * t, t) * w_hat.transpose();
    if (base.has_bias()) y.middleRows(b * t, t).rowwise() += base.bias.transpose();
  }
}

}  // namespace lvla
