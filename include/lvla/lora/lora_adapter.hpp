// A single LoRA adapter on a frozen linear layer: y = x W0^T + g (x A^T) B^T with A (r, in),
// B (out, r) and g = alpha / r (rsLoRA: alpha / sqrt(r)), the low-rank residual W = W0 + g B A
// of the paper's preliminaries (the "Single LoRA" row of its Table 3 and the LwF-LoRA baseline).
// Initialisation follows PEFT (A kaiming-uniform or gaussian, B = 0, so a fresh adapter is a
// no-op). The hot path never forms B A; merge/unmerge do, for deployment only. This header does
// not gate, route or mix pathways (see dual_lora.hpp and experts.hpp).
#pragma once

#include <cmath>
#include <string>

#include "lvla/core/gemm.hpp"
#include "lvla/core/param_store.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/core/tensor.hpp"
#include "lvla/nn/linear.hpp"

namespace lvla {

/// \brief How the A factor of a fresh adapter is drawn (B always starts at zero).
enum class LoraInit {
  KaimingUniform,  ///< PEFT's default: A ~ U(-1/sqrt(in), 1/sqrt(in)) (kaiming_uniform, a = sqrt(5))
  Gaussian,        ///< PEFT's init_lora_weights="gaussian": A ~ N(0, (1/r)^2)
};

/// \brief Hyper-parameters of one LoRA pathway.
struct LoraConfig {
  Index rank = 16;       ///< r (the paper uses 16)
  double alpha = 16.0;   ///< PEFT's lora_alpha (the paper's gamma = 16); scale g = alpha / r
  bool rslora = false;   ///< rank-stabilised scale g = alpha / sqrt(r)
  LoraInit init = LoraInit::KaimingUniform;

  /// \brief The scale g multiplying (x A^T) B^T.
  double scale() const {
    return rslora ? alpha / std::sqrt(static_cast<double>(rank)) : alpha / static_cast<double>(rank);
  }
  /// \brief Throws lvla::Error unless 0 < rank <= min(in, out) and alpha is finite.
  void validate(const char* who, Index in, Index out) const {
    LVLA_CHECK(in > 0 && out > 0, who, ": layer shape must be positive, got in=", in, " out=", out);
    LVLA_CHECK(rank > 0, who, ": LoRA rank must be > 0, got ", rank);
    const Index limit = in < out ? in : out;
    LVLA_CHECK(rank <= limit, who, ": LoRA rank must be <= min(in, out) = ", limit, " (in=", in,
               ", out=", out, "), got ", rank);
    LVLA_CHECK(std::isfinite(alpha), who, ": lora alpha must be finite, got ", alpha);
  }
};

/// \brief The two factors of one LoRA pathway (views into a parameter store or any storage).
template <class S>
struct LoraParams {
  MatMap<S> a{nullptr, 0, 0};  // (r, in)   "lora_A"
  MatMap<S> b{nullptr, 0, 0};  // (out, r)  "lora_B"
  Index rank() const { return a.rows(); }
  Index in() const { return a.cols(); }
  Index out() const { return b.rows(); }
};

/// \brief Registers A (r, in) under `a_name` and B (out, r) under `b_name` in `group`.
template <class S>
void lora_register(ParamStore<S>& store, const std::string& group, const std::string& a_name,
                   const std::string& b_name, Index in, Index out, Index rank, LoraParams<S>& values,
                   LoraParams<S>* grads) {
  store.add(group, a_name, rank, in, &values.a, grads ? &grads->a : nullptr);
  store.add(group, b_name, out, rank, &values.b, grads ? &grads->b : nullptr);
}

/// \brief PEFT initialisation: A by `init`, B = 0.
template <class S>
void lora_init(LoraParams<S>& p, LoraInit init, Rng& rng) {
  LVLA_CHECK(p.a.data() != nullptr && p.b.data() != nullptr,
             "lora_init: parameters are not bound (finalize the parameter store)");
  if (init == LoraInit::KaimingUniform) {
    // kaiming_uniform_(a = sqrt(5)): gain sqrt(2 / 6), bound gain * sqrt(3 / fan_in) = 1/sqrt(in)
    const double bound = 1.0 / std::sqrt(static_cast<double>(p.in()));
    rng.fill_uniform(p.a, -bound, bound);
  } else {
    rng.fill_normal(p.a, 1.0 / static_cast<double>(p.rank()));
  }
  p.b.setZero();
}

namespace detail {
template <class S>
void lora_check(const char* fn, const LoraParams<S>& p, Index x_cols) {
  LVLA_CHECK(p.a.data() != nullptr && p.b.data() != nullptr, fn,
             ": LoRA parameters are not bound (finalize the parameter store)");
  if (x_cols != p.in())
    throw Error(detail::cat(fn, ": input has ", x_cols, " features, the adapter expects ", p.in()));
}
}  // namespace detail

/// \brief y += g (x A^T) B^T, keeping u = x A^T for backward.
/// \param x (N, in)   \param y (N, out)   \param u (N, r) resized here
template <class S>
void lora_forward(const LoraParams<S>& p, S scale, const CRef<S>& x, MRef<S> y, Mat<S>& u,
                  GemmWorkspace<S>& ws) {
  detail::lora_check("lora_forward", p, x.cols());
  check_shape("lora_forward: y", y.rows(), y.cols(), x.rows(), p.out());
  ensure_shape(u, x.rows(), p.rank());
  gemm(false, true, S(1), x, p.a, S(0), u, ws);      // u = x A^T
  gemm(false, true, scale, u, p.b, S(1), y, ws);     // y += g u B^T
}

/// \brief Backward of lora_forward: adds dL/dx into *dx (if not null) and dL/dA, dL/dB into
/// *grads (if not null). `du` (N, r) is scratch.
/// \param x (N, in)  \param u (N, r) from forward  \param dy (N, out)
template <class S>
void lora_backward(const LoraParams<S>& p, S scale, const CRef<S>& x, const CRef<S>& u,
                   const CRef<S>& dy, Mat<S>* dx, LoraParams<S>* grads, Mat<S>& du,
                   GemmWorkspace<S>& ws) {
  detail::lora_check("lora_backward", p, x.cols());
  check_shape("lora_backward: u", u.rows(), u.cols(), x.rows(), p.rank());
  check_shape("lora_backward: dy", dy.rows(), dy.cols(), x.rows(), p.out());
  // forward: y += g u B^T, u = x A^T
  ensure_shape(du, x.rows(), p.rank());
  gemm(false, false, scale, dy, p.b, S(0), du, ws);  // du = g dy B
  if (grads) {
    gemm(true, false, scale, dy, u, S(1), grads->b, ws);  // dB += g dy^T u
    gemm(true, false, S(1), du, x, S(1), grads->a, ws);   // dA += du^T x
  }
  if (dx) {
    check_shape("lora_backward: dx", dx->rows(), dx->cols(), x.rows(), p.in());
    gemm(false, false, S(1), du, p.a, S(1), *dx, ws);  // dx += du A
  }
}

/// \brief The materialised update g B A (out, in): the slow reference, and what merge adds.
template <class S>
Mat<S> lora_delta_ref(const LoraParams<S>& p, S scale) {
  LVLA_CHECK(p.a.data() != nullptr && p.b.data() != nullptr,
             "lora_delta_ref: parameters are not bound");
  Mat<S> delta(p.out(), p.in());  // (out, in)
  delta.noalias() = scale * (p.b * p.a);
  return delta;
}

/// \brief A single LoRA pathway riding on a frozen Linear through the LinearAdapter hook.
///
/// Owns its parameter and gradient views (bound by register_params + ParamStore::finalize), so
/// it must stay at one address once registered (hold it by unique_ptr). An adapter object is used
/// by one thread at a time: backward keeps its scratch inside it. While merged, forward_add adds
/// nothing (the base weight already holds W0 + g B A) and backward throws.
template <class S>
class LoraAdapter final : public LinearAdapter<S> {
 public:
  /// \brief An adapter for a layer with `in` inputs and `out` outputs; throws lvla::Error on a
  /// rank of 0 or above min(in, out).
  LoraAdapter(Index in, Index out, const LoraConfig& cfg) : cfg_(cfg), in_(in), out_(out) {
    cfg_.validate("LoraAdapter", in, out);
  }
  LoraAdapter(const LoraAdapter&) = delete;
  LoraAdapter& operator=(const LoraAdapter&) = delete;

  /// \brief Registers `<module>.lora_A.weight` (r, in) and `<module>.lora_B.weight` (out, r)
  /// (PEFT's names) in `group`.
  void register_params(ParamStore<S>& store, const std::string& group, const std::string& module) {
    lora_register(store, group, module + ".lora_A.weight", module + ".lora_B.weight", in_, out_,
                  cfg_.rank, p_, &dp_);
  }
  /// \brief PEFT initialisation (after the store is finalized).
  void init(Rng& rng) { lora_init(p_, cfg_.init, rng); }

  const LoraConfig& config() const { return cfg_; }
  Index in() const { return in_; }
  Index out() const { return out_; }
  S scale() const { return static_cast<S>(cfg_.scale()); }
  LoraParams<S>& params() { return p_; }
  const LoraParams<S>& params() const { return p_; }
  LoraParams<S>& grads() { return dp_; }
  bool merged() const { return merged_; }

  /// y += g (x A^T) B^T; cache.act = u (N, r).
  void forward_add(const CRef<S>& x, MRef<S> y, const AdapterContext<S>& ctx,
                   LinearAdapterCache<S>& cache, GemmWorkspace<S>& ws) const override {
    if (merged_) return;
    lora_forward(p_, scale(), x, y, cache.act, ws);
  }
  /// W0 + g B A, one weight for every sample (nothing while merged into W0: the base holds it).
  bool merged_weights(const Mat<S>& w0, const AdapterContext<S>& ctx, std::vector<Mat<S>>& w,
                      GemmWorkspace<S>& ws) const override {
    (void)ctx;
    if (merged_) return false;
    check_shape("LoraAdapter::merged_weights: W0", w0.rows(), w0.cols(), out_, in_);
    w.resize(1);
    w[0] = w0;
    gemm(false, false, scale(), p_.b, p_.a, S(1), w[0], ws);
    return true;
  }
  /// Adds into *dx and into the gradient views; every sample's rows contribute.
  void backward(const CRef<S>& x, const CRef<S>& dy, Mat<S>* dx, const AdapterContext<S>& ctx,
                const LinearAdapterCache<S>& cache, GemmWorkspace<S>& ws) const override {
    LVLA_CHECK(!merged_, "LoraAdapter::backward: the adapter is merged into its base weight; "
               "unmerge before training");
    LoraParams<S>* g = dp_.a.data() ? &dp_ : nullptr;
    lora_backward(p_, scale(), x, cache.act, dy, dx, g, du_, ws);
  }

  /// \brief W0 <- W0 + g B A, keeping an exact copy of W0 for unmerge.
  void merge(LinearParams<S>& base) {
    LVLA_CHECK(!merged_, "LoraAdapter::merge: already merged");
    check_shape("LoraAdapter::merge: base weight", base.weight.rows(), base.weight.cols(), out_, in_);
    backup_ = base.weight;
    base.weight += lora_delta_ref(p_, scale());
    merged_ = true;
  }
  /// \brief Restores W0 bit for bit from the copy merge kept (not by subtracting g B A).
  void unmerge(LinearParams<S>& base) {
    LVLA_CHECK(merged_, "LoraAdapter::unmerge: not merged");
    check_shape("LoraAdapter::unmerge: base weight", base.weight.rows(), base.weight.cols(), out_, in_);
    base.weight = backup_;
    backup_.resize(0, 0);
    merged_ = false;
  }

 private:
  LoraConfig cfg_;
  Index in_, out_;
  LoraParams<S> p_;          // values
  mutable LoraParams<S> dp_; // gradient views into the store (see Linear::dw)
  Mat<S> backup_;          // (out, in) W0 while merged
  bool merged_ = false;
  mutable Mat<S> du_;      // (N, r) backward scratch
};

}  // namespace lvla
