// Position-independent vectorised element-wise functions and sums.
//
// Eigen evaluates `row.array().exp()` or `row.sum()` with packets from the first aligned address
// and plain scalar code for the elements before it and after the last whole packet; its scalar
// exp is not its packet exp, and the partial sums of a reduction depend on where the packets
// start. A row's bits would then depend on its address, i.e. on how many rows precede it in a
// batch. The helpers here pass every element through the same packet code (blocks of kLanes
// values, the last one zero-padded) and sum in a fixed order, so a row's result depends only on
// its values and length: a lone observation and the same observation in a batch agree bit for bit.
#pragma once

#include <Eigen/Core>

#include "lvla/core/tensor.hpp"

namespace lvla {
namespace detail {

/// Values per block: a multiple of every packet size of float and double up to AVX-512.
inline constexpr Index kLanes = 16;
template <class S>
using LaneBlock = Eigen::Array<S, kLanes, 1>;

/// \brief out[j] = f(out[j], a[j], b[j]) for j < n, each block of kLanes values through f's
/// vectorised code (a and b may be null when f ignores them; out may equal a or b).
template <class S, class F>
void lanes_apply(Index n, S* out, const S* a, const S* b, F&& f) {
  LaneBlock<S> o, x, y;
  Index j = 0;
  for (; j + kLanes <= n; j += kLanes) {
    o = Eigen::Map<const LaneBlock<S>>(out + j);
    if (a) x = Eigen::Map<const LaneBlock<S>>(a + j);
    if (b) y = Eigen::Map<const LaneBlock<S>>(b + j);
    Eigen::Map<LaneBlock<S>>(out + j) = f(o, x, y);
  }
  if (j < n) {
    const Index r = n - j;
    o.setZero();
    x.setZero();
    y.setZero();
    o.head(r) = Eigen::Map<const Eigen::Array<S, Eigen::Dynamic, 1>>(out + j, r);
    if (a) x.head(r) = Eigen::Map<const Eigen::Array<S, Eigen::Dynamic, 1>>(a + j, r);
    if (b) y.head(r) = Eigen::Map<const Eigen::Array<S, Eigen::Dynamic, 1>>(b + j, r);
    const LaneBlock<S> res = f(o, x, y);
    Eigen::Map<Eigen::Array<S, Eigen::Dynamic, 1>>(out + j, r) = res.head(r);
  }
}

/// \brief p[j] = f(p[j]) for j < n (lanes_apply of one operand).
template <class S, class F>
void lanes_unary(Index n, S* p, F&& f) {
  lanes_apply<S>(n, p, nullptr, nullptr,
                 [&f](const LaneBlock<S>& v, const LaneBlock<S>&, const LaneBlock<S>&) -> LaneBlock<S> { return f(v); });
}

/// \brief m(r, j) = f(m(r, j)) row by row (lanes_unary of every row of a row-major matrix).
template <class S, class F>
void lanes_rows(Mat<S>& m, F&& f) {
  for (Index r = 0; r < m.rows(); ++r) lanes_unary<S>(m.cols(), m.row(r).data(), f);
}

/// \brief sum of p[0..n) in a fixed order: kLanes partial sums over the blocks, then Eigen's
/// reduction of the kLanes partial sums (the same code for every row).
template <class S>
S lanes_sum(const S* p, Index n) {
  LaneBlock<S> acc = LaneBlock<S>::Zero();
  Index j = 0;
  for (; j + kLanes <= n; j += kLanes) acc += Eigen::Map<const LaneBlock<S>>(p + j);
  for (Index r = 0; j < n; ++j, ++r) acc[r] += p[j];
  return acc.sum();
}

/// \brief sum of p[j] * q[j] for j < n in lanes_sum's fixed order.
template <class S>
S lanes_dot(const S* p, const S* q, Index n) {
  LaneBlock<S> acc = LaneBlock<S>::Zero();
  Index j = 0;
  for (; j + kLanes <= n; j += kLanes)
    acc += Eigen::Map<const LaneBlock<S>>(p + j) * Eigen::Map<const LaneBlock<S>>(q + j);
  for (Index r = 0; j < n; ++j, ++r) acc[r] += p[j] * q[j];
  return acc.sum();
}

}  // namespace detail
}  // namespace lvla
