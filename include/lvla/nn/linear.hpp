// Linear layer y = x W^T + b, forward and exact backward, plus the hook that lets a low-rank
// adapter (lvla/lora) ride on a frozen linear without nn knowing about LoRA.
//
// Two levels: free functions on raw LinearParams (the llm.c style: `linear_forward(p, x, y)`,
// `linear_backward(p, x, dy, dx, grads)` where backward adds into dx and grads and a null grads
// pointer means frozen), and the module `Linear<S>` that attention and MLPs use, which owns its
// parameter views, its gradient views (null when frozen) and an optional LinearAdapter.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "lvla/core/gemm.hpp"
#include "lvla/core/param_store.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief Weights of a linear layer (views into a parameter store or any storage).
template <class S>
struct LinearParams {
  MatMap<S> weight{nullptr, 0, 0};  // (out, in)
  VecMap<S> bias{nullptr, 0};       // (out), empty when the layer has no bias
  Index in() const { return weight.cols(); }
  Index out() const { return weight.rows(); }
  bool has_bias() const { return bias.size() > 0; }
};

/// \brief Registers weight (out, in) and optional bias (out) under `name`.weight / `name`.bias.
template <class S>
void linear_register(ParamStore<S>& store, const std::string& group, const std::string& name,
                     Index in, Index out, bool bias, LinearParams<S>& values,
                     NoDeduce<LinearParams<S>>* grads) {
  check_positive("linear_register: in", in);
  check_positive("linear_register: out", out);
  store.add(group, name + ".weight", out, in, &values.weight, grads ? &grads->weight : nullptr);
  if (bias) store.add(group, name + ".bias", out, &values.bias, grads ? &grads->bias : nullptr);
}

/// \brief PyTorch's default init: weight and bias ~ U(-1/sqrt(in), 1/sqrt(in)).
template <class S>
void linear_init(LinearParams<S>& p, Rng& rng, double gain = 1.0) {
  const double bound = gain / std::sqrt(static_cast<double>(p.in()));
  rng.fill_uniform(p.weight, -bound, bound);
  if (p.has_bias()) rng.fill_uniform(p.bias, -bound, bound);
}

namespace detail {
template <class S>
void linear_check(const char* fn, const LinearParams<S>& p, Index x_cols) {
  LVLA_CHECK(p.weight.data() != nullptr, fn, ": weight is not bound (finalize the parameter store)");
  if (x_cols != p.in())
    throw Error(detail::cat(fn, ": input has ", x_cols, " features, the layer expects ", p.in()));
  LVLA_CHECK(p.bias.size() == 0 || (p.bias.size() == p.out() && p.bias.data() != nullptr), fn, ": bias has ",
             p.bias.size(), " values, the layer has ", p.out(), " outputs (or no bias: 0)");
}
}  // namespace detail

/// \brief y = x W^T + b.
/// \param x (N, in)   \param y (N, out), sized by the caller; overwritten
template <class S>
void linear_forward(const LinearParams<S>& p, const CRef<S>& x, MRef<S> y, GemmWorkspace<S>& ws) {
  detail::linear_check("linear_forward", p, x.cols());
  check_shape("linear_forward: y", y.rows(), y.cols(), x.rows(), p.out());
  gemm(false, true, S(1), x, p.weight, S(0), y, ws);
  if (p.has_bias()) y.rowwise() += p.bias.transpose();
}

/// \brief Backward of linear_forward. Adds dL/dx into *dx (if not null) and dL/dW, dL/db into
/// *grads (if not null: a null grads pointer means the layer is frozen).
/// \param x (N, in) the forward input   \param dy (N, out)   \param dx (N, in)
template <class S>
void linear_backward(const LinearParams<S>& p, const CRef<S>& x, const CRef<S>& dy, NoDeduce<Mat<S>>* dx,
                     NoDeduce<LinearParams<S>>* grads, GemmWorkspace<S>& ws) {
  detail::linear_check("linear_backward", p, x.cols());
  check_shape("linear_backward: dy", dy.rows(), dy.cols(), x.rows(), p.out());
  // forward: y = x W^T + b
  if (dx) {
    check_shape("linear_backward: dx", dx->rows(), dx->cols(), x.rows(), p.in());
    gemm(false, false, S(1), dy, p.weight, S(1), *dx, ws);  // dx += dy W
  }
  if (grads) {
    LVLA_CHECK(!p.has_bias() || grads->bias.size() == p.out(), "linear_backward: the bias gradient has ",
               grads->bias.size(), " values, the layer has ", p.out(), " outputs");
    gemm(true, false, S(1), dy, x, S(1), grads->weight, ws);  // dW += dy^T x
    if (p.has_bias()) grads->bias.noalias() += dy.colwise().sum().transpose();
  }
}

// ---- the adapter hook -----------------------------------------------------------------------

/// \brief Per-batch values an adapter set computes once before a model's forward, and the
/// gradient its adapters collect for them during backward: the dual LoRA gate's alpha (B, L),
/// one column per gated layer, or the experts router's pi (B, E). It belongs to the caller's
/// workspace, not to the model, so one model serves any number of workspaces (threads) at once.
/// AdapterSet::forward_begin fills it and AdapterSet::backward_end backpropagates `grad`.
template <class S>
struct AdapterBatch {
  Mat<S> values;         // (B, K) what the adapters read
  Mat<S> grad;           // (B, K) dL/dvalues, added by the adapters' backward
  bool pending = false;  // a backward added into grad that backward_end has not consumed yet
  Index samples() const { return values.rows(); }
};

template <class S>
class LinearAdapter;

/// \brief Adapted weights merged for one batch (VlaPolicy's merged sampling): for an adapter,
/// either one (out, in) weight W0 + delta shared by every sample (a single LoRA) or one per
/// sample (a gated update, whose delta depends on the sample's gate values). A Linear whose
/// adapter has an entry computes y = x W^T + b with them instead of running the adapter, which
/// is exact up to float rounding. Built by AdapterSet::merge_weights; valid while the weights and
/// the batch's gate values it was built from are unchanged.
template <class S>
struct MergedWeights {
  std::vector<std::pair<const LinearAdapter<S>*, std::vector<Mat<S>>>> entries;
  const std::vector<Mat<S>>* find(const LinearAdapter<S>* a) const {
    for (const auto& e : entries)
      if (e.first == a) return &e.second;
    return nullptr;
  }
};

/// \brief Per-call information an adapter may need: the per-sample gate context, the batch's
/// per-sample adapter values and the replay mask that routes gradients (see lvla/lora). Rows of
/// x are grouped by sample: rows [b * tokens_per_sample, (b + 1) * tokens_per_sample) belong to
/// sample b.
template <class S>
struct AdapterContext {
  const Mat<S>* context = nullptr;                   // (B, Dc) pooled frozen prefix features
  Index tokens_per_sample = 0;                       // rows of x per sample (0: unknown)
  const std::vector<unsigned char>* replay = nullptr;  // (B) 1 = replay sample, 0 = current
  bool bypass = false;  // true: run the frozen layers only (e.g. the gate's frozen context pass)
  AdapterBatch<S>* batch = nullptr;  // the gate's (router's) values, set by AdapterSet::forward_begin
  const MergedWeights<S>* merged = nullptr;  // forward only: merged weights replace the adapters that have them
  Index samples(Index rows) const {
    return tokens_per_sample > 0 ? rows / tokens_per_sample : 0;
  }
};

/// \brief What an adapter keeps from forward for backward.
template <class S>
struct LinearAdapterCache {
  Mat<S> act;   // adapter-specific activations, e.g. the low-rank u = x A^T (N, r_total)
  Mat<S> gate;  // adapter-specific per-sample gate values, e.g. alpha (B, 1)
};

/// \brief Interface of an adapter that adds a correction to a frozen linear's output.
/// Implementations live in lvla/lora; nn only calls them.
template <class S>
class LinearAdapter {
 public:
  virtual ~LinearAdapter() = default;
  /// y += delta(x); x (N, in), y (N, out).
  virtual void forward_add(const CRef<S>& x, MRef<S> y, const AdapterContext<S>& ctx,
                           LinearAdapterCache<S>& cache, GemmWorkspace<S>& ws) const = 0;
  /// Adds the adapter's contribution to dL/dx into *dx (if not null) and its parameter
  /// gradients into its own gradient views.
  virtual void backward(const CRef<S>& x, const CRef<S>& dy, Mat<S>* dx,
                        const AdapterContext<S>& ctx, const LinearAdapterCache<S>& cache,
                        GemmWorkspace<S>& ws) const = 0;
  /// Writes the merged weight W0 + delta (out, in) of this batch into `w`: one matrix when the
  /// update is the same for every sample, else one per sample of ctx.batch; returns false (the
  /// default) when the kind has no merged form, and the layer then runs unmerged.
  virtual bool merged_weights(const Mat<S>& w0, const AdapterContext<S>& ctx, std::vector<Mat<S>>& w,
                              GemmWorkspace<S>& ws) const {
    (void)w0, (void)ctx, (void)w, (void)ws;
    return false;
  }
};

/// \brief A linear module: frozen or trainable weights plus an optional adapter.
template <class S>
struct Linear {
  LinearParams<S> w;                     // values
  /// Gradient views into the parameter store. The gradients are the store's, not the model's
  /// state, so backward writes them through a const model (hence mutable).
  mutable LinearParams<S> dw;
  bool trainable = true;                 // false: backward computes dx only
  const LinearAdapter<S>* adapter = nullptr;  // optional correction (not owned)
  Index in() const { return w.in(); }
  Index out() const { return w.out(); }
};

/// \brief What a Linear module keeps from forward.
template <class S>
struct LinearCache {
  LinearAdapterCache<S> adapter;
};

/// \brief Registers a Linear module's tensors in `group`.
template <class S>
void linear_register(ParamStore<S>& store, const std::string& group, const std::string& name,
                     Index in, Index out, bool bias, Linear<S>& lin) {
  linear_register(store, group, name, in, out, bias, lin.w, &lin.dw);
}

/// \brief y = x W^T + b (+ adapter(x)).  x (N, in), y (N, out) sized by the caller.
template <class S>
void linear_forward(const Linear<S>& l, const CRef<S>& x, MRef<S> y, LinearCache<S>& cache,
                    const AdapterContext<S>& ctx, GemmWorkspace<S>& ws) {
  if (l.adapter && !ctx.bypass && ctx.merged) {
    if (const std::vector<Mat<S>>* w = ctx.merged->find(l.adapter)) {
      check_cols("linear_forward: x", x.cols(), l.in());
      check_shape("linear_forward: y", y.rows(), y.cols(), x.rows(), l.out());
      const Index n = static_cast<Index>(w->size());
      LVLA_CHECK(n >= 1 && x.rows() % n == 0, "linear_forward: ", n, " merged weights for ", x.rows(), " rows");
      const Index t = x.rows() / n;
      for (Index b = 0; b < n; ++b)
        gemm(false, true, S(1), x.middleRows(b * t, t), (*w)[static_cast<std::size_t>(b)], S(0), y.middleRows(b * t, t), ws);
      if (l.w.has_bias()) y.rowwise() += l.w.bias.transpose();
      return;
    }
  }
  linear_forward(l.w, x, y, ws);
  if (l.adapter && !ctx.bypass) l.adapter->forward_add(x, y, ctx, cache.adapter, ws);
}

/// \brief Backward of the module: adds into *dx, into l.dw when trainable, and into the
/// adapter's gradients.
template <class S>
void linear_backward(const Linear<S>& l, const CRef<S>& x, const CRef<S>& dy, NoDeduce<Mat<S>>* dx,
                     const LinearCache<S>& cache, const AdapterContext<S>& ctx,
                     GemmWorkspace<S>& ws) {
  LinearParams<S>* g = l.trainable ? &l.dw : nullptr;
  linear_backward(l.w, x, dy, dx, g, ws);
  if (l.adapter && !ctx.bypass) l.adapter->backward(x, dy, dx, ctx, cache.adapter, ws);
}

}  // namespace lvla
