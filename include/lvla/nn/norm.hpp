// LayerNorm and RMSNorm over the last dimension of a (N, C) token matrix, with exact backward.
//
// LayerNorm: y = (x - mean) / sqrt(var + eps) * gain + bias (biased variance, as PyTorch).
// RMSNorm:   y = x / sqrt(mean(x^2) + eps) * gain.
// One NormParams type serves both; `bias` is empty for RMSNorm.
#pragma once

#include <cmath>
#include <string>

#include "lvla/core/lanes.hpp"
#include "lvla/core/threads.hpp"
#include "lvla/core/param_store.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

enum class NormKind { LayerNorm, RMSNorm };

template <class S>
struct NormParams {
  VecMap<S> gain{nullptr, 0};  // (C)
  VecMap<S> bias{nullptr, 0};  // (C), LayerNorm only
  Index dim() const { return gain.size(); }
};

struct NormConfig {
  NormKind kind = NormKind::LayerNorm;
  double eps = 1e-5;
};

template <class S>
struct NormCache {
  Mat<S> xhat;  // (N, C) normalised input before gain/bias
  Vec<S> rstd;  // (N) 1 / sqrt(var + eps) (or of mean square for RMSNorm)
};

/// \brief Registers `name`.weight (C) and, for LayerNorm, `name`.bias (C).
template <class S>
void norm_register(ParamStore<S>& store, const std::string& group, const std::string& name,
                   Index dim, const NormConfig& cfg, NormParams<S>& p, NoDeduce<NormParams<S>>* g) {
  check_positive("norm_register: dim", dim);
  store.add(group, name + ".weight", dim, &p.gain, g ? &g->gain : nullptr);
  if (cfg.kind == NormKind::LayerNorm)
    store.add(group, name + ".bias", dim, &p.bias, g ? &g->bias : nullptr);
}

/// \brief Gain 1, bias 0.
template <class S>
void norm_init(NormParams<S>& p) {
  p.gain.setOnes();
  if (p.bias.size()) p.bias.setZero();
}

namespace detail {
// The parameters must be bound and sized for `cfg`: LayerNorm needs a bias of the gain's size.
template <class S>
void norm_check_params(const char* fn, const NormConfig& cfg, const NormParams<S>& p) {
  LVLA_CHECK(p.gain.data() != nullptr, fn, ": parameters are not bound");
  if (cfg.kind == NormKind::LayerNorm)
    LVLA_CHECK(p.bias.data() != nullptr && p.bias.size() == p.dim(), fn, ": LayerNorm needs a bias of ",
               p.dim(), " values, the parameters have ", p.bias.size(),
               " (were they registered with NormKind::RMSNorm?)");
}
}  // namespace detail

/// \brief y = norm(x).  x (N, C), y (N, C) sized by the caller.
template <class S>
void norm_forward(const NormConfig& cfg, const NormParams<S>& p, const CRef<S>& x, MRef<S> y,
                  NormCache<S>& cache) {
  const Index n = x.rows(), c = x.cols();
  detail::norm_check_params("norm_forward", cfg, p);
  check_cols("norm_forward: x", c, p.dim());
  check_shape("norm_forward: y", y.rows(), y.cols(), n, c);
  LVLA_CHECK(cfg.eps > 0, "norm_forward: eps must be > 0, got ", cfg.eps);
  ensure_shape(cache.xhat, n, c);
  ensure_size(cache.rstd, n);
  const bool layer = cfg.kind == NormKind::LayerNorm;
  // rows are independent: split over the threads (each row's bits do not depend on the split)
  const int threads = loop_threads(n, 8.0 * static_cast<double>(n) * static_cast<double>(c));
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1)
#endif
  for (Index i = 0; i < n; ++i) {
    S mean = layer ? detail::lanes_sum(x.data() + i * x.outerStride(), c) / S(c) : S(0);  // fixed order (lanes.hpp)
    S var = S(0);
    for (Index j = 0; j < c; ++j) {
      const S d = x(i, j) - mean;
      var += d * d;
    }
    var /= S(c);
    const S rstd = S(1) / std::sqrt(var + S(cfg.eps));
    cache.rstd[i] = rstd;
    for (Index j = 0; j < c; ++j) {
      const S xh = (x(i, j) - mean) * rstd;
      cache.xhat(i, j) = xh;
      y(i, j) = xh * p.gain[j] + (layer ? p.bias[j] : S(0));
    }
  }
}

/// \brief Adds dL/dx into dx and (if g is not null) dL/dgain, dL/dbias into g.
template <class S>
void norm_backward(const NormConfig& cfg, const NormParams<S>& p, const NormCache<S>& cache,
                   const CRef<S>& dy, MRef<S> dx, NoDeduce<NormParams<S>>* g) {
  const Index n = dy.rows(), c = dy.cols();
  check_shape("norm_backward: dy", n, c, cache.xhat.rows(), cache.xhat.cols());
  check_shape("norm_backward: dx", dx.rows(), dx.cols(), n, c);
  detail::norm_check_params("norm_backward", cfg, p);
  check_cols("norm_backward: dy", c, p.dim());
  LVLA_CHECK(cache.rstd.size() == n, "norm_backward: the cache holds ", cache.rstd.size(),
             " rows, dy has ", n, " (pass the cache of the matching norm_forward)");
  const bool layer = cfg.kind == NormKind::LayerNorm;
  if (g) {  // the gradients as the parameters: bound, a bias for LayerNorm, all of the layer's width
    detail::norm_check_params("norm_backward (gradients)", cfg, *g);
    LVLA_CHECK(g->dim() == c, "norm_backward: the gain gradient has ", g->dim(), " values, the layer has ", c);
  }
  // dL/dx row by row, split over the threads; dL/dgain and dL/dbias sum over the rows, on one
  // thread in row order, so the bits do not depend on the thread count
  const int threads = loop_threads(n, 10.0 * static_cast<double>(n) * static_cast<double>(c));
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1)
#endif
  for (Index i = 0; i < n; ++i) {
    // forward: y = xhat * gain + bias, xhat = (x - mean) * rstd
    S sum_dxhat = S(0), sum_dxhat_xhat = S(0);
    for (Index j = 0; j < c; ++j) {
      const S dxhat = dy(i, j) * p.gain[j];
      sum_dxhat += dxhat;
      sum_dxhat_xhat += dxhat * cache.xhat(i, j);
    }
    const S mean_dxhat = layer ? sum_dxhat / S(c) : S(0);
    const S mean_dxhat_xhat = sum_dxhat_xhat / S(c);
    const S rstd = cache.rstd[i];
    for (Index j = 0; j < c; ++j) {
      const S dxhat = dy(i, j) * p.gain[j];
      dx(i, j) += rstd * (dxhat - mean_dxhat - cache.xhat(i, j) * mean_dxhat_xhat);
    }
  }
  if (g) {
    for (Index i = 0; i < n; ++i)
      for (Index j = 0; j < c; ++j) {
        g->gain[j] += dy(i, j) * cache.xhat(i, j);
        if (layer) g->bias[j] += dy(i, j);
      }
  }
}

}  // namespace lvla
