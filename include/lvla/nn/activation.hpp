// Element-wise activations with exact derivatives: GELU (tanh form, as in GPT-2 and Gemma)
// and SiLU (x * sigmoid(x)). Forward writes the output; backward adds into the input gradient.
#pragma once

#include <cmath>

#include "lvla/core/threads.hpp"
#include "lvla/core/lanes.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

enum class Activation { Gelu, Silu };

namespace detail {
template <class S>
inline S gelu_tanh(S x) {
  const S k = S(0.7978845608028654);  // sqrt(2/pi)
  const S inner = k * (x + S(0.044715) * x * x * x);
  return S(0.5) * x * (S(1) + std::tanh(inner));
}
template <class S>
inline S gelu_tanh_grad(S x) {
  const S k = S(0.7978845608028654);
  const S x2 = x * x;
  const S inner = k * (x + S(0.044715) * x2 * x);
  const S t = std::tanh(inner);
  return S(0.5) * (S(1) + t) + S(0.5) * x * (S(1) - t * t) * k * (S(1) + S(3 * 0.044715) * x2);
}
template <class S>
inline S sigmoid(S x) {
  return x >= S(0) ? S(1) / (S(1) + std::exp(-x)) : std::exp(x) / (S(1) + std::exp(x));
}
template <class S>
inline S silu(S x) {
  return x * sigmoid(x);
}
template <class S>
inline S silu_grad(S x) {
  const S s = sigmoid(x);
  return s * (S(1) + x * (S(1) - s));
}
template <class S>
inline S activate(Activation a, S x) {
  return a == Activation::Gelu ? gelu_tanh(x) : silu(x);
}
template <class S>
inline S activate_grad(Activation a, S x) {
  return a == Activation::Gelu ? gelu_tanh_grad(x) : silu_grad(x);
}
}  // namespace detail

/// \brief y = act(x) element-wise.  x, y (N, D); y sized by the caller (may alias x).
/// Performance: Eigen array expressions on blocks of detail::kLanes values, so float tanh / exp
/// are vectorised; every element takes the same packet code, so a row's values do not depend
/// on its position in the batch (detail::lanes_apply).
template <class S>
void activation_forward(Activation a, const CRef<S>& x, MRef<S> y) {
  check_shape("activation_forward: y", y.rows(), y.cols(), x.rows(), x.cols());
  using B = detail::LaneBlock<S>;
  const S k = S(0.7978845608028654);  // sqrt(2/pi)
  const S c = S(0.044715);
  if (x.cols() == 0) return;
  // rows split over the threads (element-wise: the bits do not depend on the split)
  const int threads = loop_threads(x.rows(), 20.0 * static_cast<double>(x.rows()) * static_cast<double>(x.cols()));
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1)
#endif
  for (Index r = 0; r < x.rows(); ++r) {
    if (a == Activation::Gelu)
      detail::lanes_apply<S>(x.cols(), y.data() + r * y.outerStride(), x.data() + r * x.outerStride(), nullptr, [k, c](const B&, const B& v, const B&) -> B {
        return S(0.5) * v * (S(1) + (k * (v + c * v.cube())).tanh());
      });
    else  // x * sigmoid(x); exp(-x) overflows to inf for very negative x and the product is then -0
      detail::lanes_apply<S>(x.cols(), y.data() + r * y.outerStride(), x.data() + r * x.outerStride(), nullptr,
                             [](const B&, const B& v, const B&) -> B { return v / (S(1) + (-v).exp()); });
  }
}

/// \brief dx += dy * act'(x).  x is the forward input.
template <class S>
void activation_backward(Activation a, const CRef<S>& x, const CRef<S>& dy, MRef<S> dx) {
  check_shape("activation_backward: dy", dy.rows(), dy.cols(), x.rows(), x.cols());
  check_shape("activation_backward: dx", dx.rows(), dx.cols(), x.rows(), x.cols());
  using B = detail::LaneBlock<S>;
  const S k = S(0.7978845608028654);
  const S c = S(0.044715);
  if (x.cols() == 0) return;
  const int threads = loop_threads(x.rows(), 30.0 * static_cast<double>(x.rows()) * static_cast<double>(x.cols()));
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1)
#endif
  for (Index r = 0; r < x.rows(); ++r) {
    if (a == Activation::Gelu)
      detail::lanes_apply<S>(x.cols(), dx.data() + r * dx.outerStride(), x.data() + r * x.outerStride(), dy.data() + r * dy.outerStride(), [k, c](const B& o, const B& v, const B& g) -> B {
        const B t = (k * (v + c * v.cube())).tanh();
        return o + g * (S(0.5) * (S(1) + t) + S(0.5) * v * (S(1) - t.square()) * k * (S(1) + S(3) * c * v.square()));
      });
    else
      detail::lanes_apply<S>(x.cols(), dx.data() + r * dx.outerStride(), x.data() + r * x.outerStride(), dy.data() + r * dy.outerStride(), [](const B& o, const B& v, const B& g) -> B {
        const B sig = S(1) / (S(1) + (-v).exp());
        return o + g * (sig * (S(1) + v * (S(1) - sig)));
      });
  }
}

}  // namespace lvla
