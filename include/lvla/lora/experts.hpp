// Per-task LoRA experts with a router and a shared adapter: the AtomicVLA-style baseline, in our
// reading of that paper's abstract (a new skill gets a new expert, earlier experts are kept
// frozen, a router picks among them from the input, and a shared adapter carries what the
// skills have in common). Per sample b: y += g (sum_e pi(b, e) (x A_e^T) B_e^T + (x A_s^T) B_s^T)
// with pi = softmax over the active experts of a linear router on the frozen context. It is the
// same weighted mixture as dual LoRA (detail::mixture_forward); it is not part of LifelongVLA.
#pragma once

#include <cmath>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "lvla/core/lanes.hpp"
#include "lvla/lora/mixture.hpp"

namespace lvla {

/// \brief Shape of the expert router.
struct RouterConfig {
  Index context_dim = 0;  ///< Dc
  Index max_experts = 0;  ///< E, experts allocated up front
  void validate(const char* who) const {
    LVLA_CHECK(context_dim > 0, who, ": router context_dim must be > 0, got ", context_dim);
    LVLA_CHECK(max_experts > 0, who, ": router max_experts must be > 0, got ", max_experts);
  }
};

/// \brief What ExpertRouter::forward computes for one batch and keeps for its backward (in the
/// caller's workspace, like GateCache).
template <class S>
struct RouterCache {
  AdapterBatch<S> out;  // pi (B, E) in values; dL/dpi (B, E) in grad, added by the layers
  Mat<S> context;       // (B, Dc)
  Mat<S> dlogit;        // (B, E) backward scratch
  Index active = 0;     // experts active at forward
  GemmWorkspace<S> ws;
};

/// \brief pi(b, .) = softmax over the active experts of c_b W_r^T + b_r; inactive experts get 0.
///
/// One router serves all expert layers of a model (like the gate bank): it computes pi (B, E)
/// once per batch into a RouterCache, the layers add dL/dpi into it, and it backpropagates once.
/// Starts uniform (W_r = 0, b_r = 0). No gradient reaches the context. forward is const;
/// backward adds into the store's gradients, one thread at a time.
template <class S>
class ExpertRouter {
 public:
  explicit ExpertRouter(const RouterConfig& cfg) : cfg_(cfg) { cfg_.validate("ExpertRouter"); }
  ExpertRouter(const ExpertRouter&) = delete;
  ExpertRouter& operator=(const ExpertRouter&) = delete;

  /// \brief Registers `<name>.weight` (E, Dc) and `<name>.bias` (E) in `group`.
  void register_params(ParamStore<S>& store, const std::string& group = "experts",
                       const std::string& name = "lora_router") {
    store.add(group, name + ".weight", cfg_.max_experts, cfg_.context_dim, &weight_, &dweight_);
    store.add(group, name + ".bias", cfg_.max_experts, &bias_, &dbias_);
  }
  /// \brief Uniform routing at the start: W_r = 0, b_r = 0.
  void init() {
    LVLA_CHECK(weight_.data() != nullptr, "ExpertRouter::init: parameters are not bound");
    weight_.setZero();
    bias_.setZero();
  }

  /// \brief Number of active experts (1 after construction).
  Index active() const { return active_; }
  /// \brief Activates one more expert (the next task's); throws when all are in use.
  void activate_next() {
    LVLA_CHECK(active_ < cfg_.max_experts, "ExpertRouter::activate_next: all ", cfg_.max_experts,
               " experts are active (raise max_experts)");
    ++active_;
  }
  /// \brief Sets the number of active experts (restoring a checkpoint), 1 <= n <= E.
  void set_active(Index n) {
    LVLA_CHECK(n >= 1 && n <= cfg_.max_experts, "ExpertRouter::set_active: n must be in [1, ",
               cfg_.max_experts, "], got ", n);
    active_ = n;
  }

  /// \brief pi (B, E) for contexts (B, Dc) into cache.out.values; clears dL/dpi
  /// (cache.out.grad). Throws if the cache still holds a dL/dpi that backward() never
  /// backpropagated (the router would silently not learn).
  void forward(const CRef<S>& context, RouterCache<S>& cache) const {
    LVLA_CHECK(weight_.data() != nullptr, "ExpertRouter::forward: parameters are not bound");
    LVLA_CHECK(!cache.out.pending, "ExpertRouter::forward: the previous batch's dL/dpi was never backpropagated into the "
               "router; call AdapterSet::backward_end() (ExpertRouter::backward()) after every backward of the model");
    LVLA_CHECK(context.rows() > 0, "ExpertRouter::forward: context must have at least one sample");
    check_cols("ExpertRouter::forward: context (B, Dc)", context.cols(), cfg_.context_dim);
    const Index b = context.rows(), e = active_;
    Mat<S>& pi = cache.out.values;
    cache.context = context;
    cache.active = e;
    ensure_shape(pi, b, cfg_.max_experts);
    ensure_shape(cache.out.grad, b, cfg_.max_experts);
    gemm(false, true, S(1), cache.context, weight_, S(0), pi, cache.ws);  // logits
    pi.rowwise() += bias_.transpose();
    for (Index i = 0; i < b; ++i) {
      const S m = pi.row(i).head(e).maxCoeff();
      S* row = pi.row(i).data();  // through detail::lanes_*: a sample's pi does not depend on the batch
      detail::lanes_unary<S>(e, row, [m](const detail::LaneBlock<S>& v) -> detail::LaneBlock<S> { return (v - m).exp(); });
      pi.row(i).head(e) /= detail::lanes_sum(row, e);
      pi.row(i).tail(cfg_.max_experts - e).setZero();
    }
    cache.out.grad.setZero();
  }

  /// \brief pi (B, E) of contexts (B, Dc), for evaluation and diagnostics (no backward).
  Mat<S> pi(const CRef<S>& context) const {
    RouterCache<S> cache;
    forward(context, cache);
    return std::move(cache.out.values);
  }

  /// \brief Backpropagates the dL/dpi collected in cache.out.grad into W_r, b_r.
  void backward(RouterCache<S>& cache) {
    const Index b = cache.out.samples(), e = cache.active;
    LVLA_CHECK(b > 0 && cache.context.rows() == b, "ExpertRouter::backward: the cache holds no forward (call forward() first)");
    LVLA_CHECK(e == active_, "ExpertRouter::backward: experts were activated between forward and backward");
    const Mat<S>& pi = cache.out.values;
    const Mat<S>& dpi = cache.out.grad;
    ensure_shape(cache.dlogit, b, cfg_.max_experts);
    cache.dlogit.setZero();
    // forward: pi = softmax(logits) over the first e columns
    for (Index i = 0; i < b; ++i) {
      const S dot = pi.row(i).head(e).dot(dpi.row(i).head(e));
      cache.dlogit.row(i).head(e) = (pi.row(i).head(e).array() * (dpi.row(i).head(e).array() - dot)).matrix();
    }
    gemm(true, false, S(1), cache.dlogit, cache.context, S(1), dweight_, cache.ws);  // dW += dlogit^T c
    dbias_.noalias() += cache.dlogit.colwise().sum().transpose();
    cache.out.pending = false;
  }

  const RouterConfig& config() const { return cfg_; }
  MatMap<S>& weight() { return weight_; }
  VecMap<S>& bias() { return bias_; }
  MatMap<S>& weight_grad() { return dweight_; }
  VecMap<S>& bias_grad() { return dbias_; }

 private:
  RouterConfig cfg_;
  Index active_ = 1;
  MatMap<S> weight_{nullptr, 0, 0}, dweight_{nullptr, 0, 0};  // (E, Dc)
  VecMap<S> bias_{nullptr, 0}, dbias_{nullptr, 0};            // (E)
};

/// \brief E per-task LoRA experts plus a shared LoRA on one frozen Linear.
///
/// Only the newest active expert (index router.active() - 1) and the shared adapter receive
/// parameter gradients; older experts are frozen (AdapterSet also marks their groups frozen so
/// the optimizer leaves them alone). Every sample's rows contribute (no replay routing).
template <class S>
class ExpertLoraAdapter final : public LinearAdapter<S> {
 public:
  ExpertLoraAdapter(Index in, Index out, const LoraConfig& cfg, ExpertRouter<S>* router)
      : cfg_(cfg), in_(in), out_(out), router_(router) {
    cfg_.validate("ExpertLoraAdapter", in, out);
    LVLA_CHECK(router != nullptr, "ExpertLoraAdapter: router must not be null");
    const Index e = router->config().max_experts;
    experts_.resize(static_cast<std::size_t>(e));
    dexperts_.resize(static_cast<std::size_t>(e));
  }
  ExpertLoraAdapter(const ExpertLoraAdapter&) = delete;
  ExpertLoraAdapter& operator=(const ExpertLoraAdapter&) = delete;

  /// \brief Registers expert e as `<module>.experts.<e>.lora_A.weight` / `.lora_B.weight` in
  /// group `expert_group_prefix + e` and the shared adapter as `<module>.shared.lora_A.weight` /
  /// `.lora_B.weight` in `shared_group`.
  void register_params(ParamStore<S>& store, const std::string& shared_group,
                       const std::string& expert_group_prefix, const std::string& module) {
    lora_register(store, shared_group, module + ".shared.lora_A.weight",
                  module + ".shared.lora_B.weight", in_, out_, cfg_.rank, shared_, &dshared_);
    for (std::size_t e = 0; e < experts_.size(); ++e) {
      const std::string m = module + ".experts." + std::to_string(e);
      lora_register(store, expert_group_prefix + std::to_string(e), m + ".lora_A.weight",
                    m + ".lora_B.weight", in_, out_, cfg_.rank, experts_[e], &dexperts_[e]);
    }
  }
  /// \brief PEFT initialisation of every expert and of the shared adapter.
  void init(Rng& rng) {
    lora_init(shared_, cfg_.init, rng);
    for (LoraParams<S>& p : experts_) lora_init(p, cfg_.init, rng);
  }

  const LoraConfig& config() const { return cfg_; }
  S scale() const { return static_cast<S>(cfg_.scale()); }
  LoraParams<S>& expert(Index e) { return experts_[check_expert("expert", e)]; }
  LoraParams<S>& expert_grads(Index e) { return dexperts_[check_expert("expert_grads", e)]; }
  LoraParams<S>& shared() { return shared_; }
  LoraParams<S>& shared_grads() { return dshared_; }

  /// y += g (sum over active e of pi(b, e) x A_e^T B_e^T + x A_s^T B_s^T).
  void forward_add(const CRef<S>& x, MRef<S> y, const AdapterContext<S>& ctx,
                   LinearAdapterCache<S>& cache, GemmWorkspace<S>& ws) const override {
    check_call("ExpertLoraAdapter::forward_add", x, ctx);
    check_shape("ExpertLoraAdapter::forward_add: y", y.rows(), y.cols(), x.rows(), out_);
    const Index e = router_->active();
    refresh_paths(e);
    const Mat<S>& pi = ctx.batch->values;  // (B, E)
    ensure_shape(cache.gate, pi.rows(), e + 1);
    cache.gate.leftCols(e) = pi.leftCols(e);
    cache.gate.col(e).setOnes();  // the shared adapter, weight 1
    detail::mixture_forward(paths_, cfg_.rank, scale(), cache.gate, x, y, cache.act, ws);
  }

  void backward(const CRef<S>& x, const CRef<S>& dy, Mat<S>* dx, const AdapterContext<S>& ctx,
                const LinearAdapterCache<S>& cache, GemmWorkspace<S>& ws) const override {
    check_call("ExpertLoraAdapter::backward", x, ctx);
    check_shape("ExpertLoraAdapter::backward: dy", dy.rows(), dy.cols(), x.rows(), out_);
    const Index e = router_->active();
    LVLA_CHECK(cache.gate.rows() == ctx.batch->samples() && cache.gate.cols() == e + 1,
               "ExpertLoraAdapter::backward: the cache does not come from forward_add on this "
               "batch (or experts were activated in between)");
    if (dx) check_shape("ExpertLoraAdapter::backward: dx", dx->rows(), dx->cols(), x.rows(), in_);
    refresh_paths(e);
    detail::mixture_backward(paths_, cfg_.rank, scale(), cache.gate, nullptr, x, cache.act, dy, dx,
                             dweights_, dv_, ws);
    ctx.batch->grad.leftCols(e) += dweights_.leftCols(e);
    ctx.batch->pending = true;
  }

 private:
  std::size_t check_expert(const char* fn, Index e) const {
    LVLA_CHECK(e >= 0 && e < static_cast<Index>(experts_.size()), "ExpertLoraAdapter::", fn, ": expert ", e,
               " is outside [0, ", experts_.size(), ")");
    return static_cast<std::size_t>(e);
  }
  void check_call(const char* fn, const CRef<S>& x, const AdapterContext<S>& ctx) const {
    LVLA_CHECK(shared_.a.data() != nullptr, fn, ": parameters are not bound (finalize the store)");
    LVLA_CHECK(x.cols() == in_, fn, ": x has ", x.cols(), " features, the layer expects ", in_);
    LVLA_CHECK(ctx.batch != nullptr && ctx.batch->samples() > 0, fn,
               ": the context carries no router weights for this batch (call AdapterSet::forward_begin(ctx, cache) first)");
    const Index b = ctx.batch->samples(), e = router_->config().max_experts;
    LVLA_CHECK(ctx.batch->values.cols() == e && ctx.batch->grad.rows() == b && ctx.batch->grad.cols() == e, fn,
               ": the context's per-batch values are (", b, ", ", ctx.batch->values.cols(), "), the router has ", e,
               " experts (another adapter set's cache?)");
    if (ctx.context)
      LVLA_CHECK(ctx.context->rows() == b, fn, ": the context has ", ctx.context->rows(),
                 " samples but the router was run on ", b);
    detail::mixture_rows_per_sample(fn, x.rows(), b);
  }
  // Active experts, then the shared adapter; only the newest expert and the shared one learn.
  void refresh_paths(Index e) const {
    if (static_cast<Index>(paths_.size()) == e + 1) return;
    paths_.clear();
    for (Index i = 0; i < e; ++i)
      paths_.push_back(detail::LoraPath<S>{&experts_[static_cast<std::size_t>(i)],
                                           i == e - 1 ? &dexperts_[static_cast<std::size_t>(i)] : nullptr,
                                           detail::RowFilter::All});
    paths_.push_back(detail::LoraPath<S>{&shared_, &dshared_, detail::RowFilter::All});
  }

  LoraConfig cfg_;
  Index in_, out_;
  ExpertRouter<S>* router_;
  std::vector<LoraParams<S>> experts_;             // E experts: values
  mutable std::vector<LoraParams<S>> dexperts_;    // their gradient views into the store (see Linear::dw)
  LoraParams<S> shared_;                           // shared adapter
  mutable LoraParams<S> dshared_;
  mutable std::vector<detail::LoraPath<S>> paths_;
  mutable Mat<S> dweights_, dv_;  // (B, e + 1), (N, (e + 1) r) scratch
};

}  // namespace lvla
