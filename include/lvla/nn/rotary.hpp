// Rotary position embedding (RoPE, Su et al. 2021) in the rotate-half layout used by Gemma and
// LLaMA: inside each head of width dh, feature d pairs with d + dh/2 and the pair is rotated by
// pos * base^(-2d/dh). Backward is the inverse rotation. Applied to queries and keys only.
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include "lvla/core/threads.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief Cos / sin table for positions first_pos .. first_pos + tokens - 1 (reused while the
/// layout is unchanged, so the hot path does no trigonometry).
template <class S>
struct RotaryTable {
  Index first_pos = -1, tokens = 0, head_dim = 0;
  double base = 0.0;
  Mat<S> cos, sin;  // (tokens, head_dim / 2)
  void prepare(Index first, Index t, Index dh, double b) {
    if (first == first_pos && t == tokens && dh == head_dim && b == base) return;
    first_pos = first;
    tokens = t;
    head_dim = dh;
    base = b;
    const Index half = dh / 2;
    cos.resize(t, half);
    sin.resize(t, half);
    for (Index d = 0; d < half; ++d) {
      const double freq = std::pow(b, -2.0 * static_cast<double>(d) / static_cast<double>(dh));
      for (Index i = 0; i < t; ++i) {
        const double angle = static_cast<double>(first + i) * freq;
        cos(i, d) = static_cast<S>(std::cos(angle));
        sin(i, d) = static_cast<S>(std::sin(angle));
      }
    }
  }
};

namespace detail {

// Rotates one row of `heads` heads of width dh by the table's row i (sign -1: the inverse).
template <class S>
inline void rotate_row(S* row, Index heads, Index dh, const RotaryTable<S>& table, Index i, S sign) {
  const Index half = dh / 2;
  for (Index h = 0; h < heads; ++h) {
    S* a = row + h * dh;
    S* b = a + half;
    for (Index d = 0; d < half; ++d) {
      const S cs = table.cos(i, d), sn = sign * table.sin(i, d);
      const S a0 = a[d], b0 = b[d];
      a[d] = a0 * cs - b0 * sn;
      b[d] = a0 * sn + b0 * cs;
    }
  }
}

}  // namespace detail

/// \brief Rotates x (B*T, C) in place; row b*T + i has position first_pos + i.
/// \param inverse  rotate by -angle (the backward pass of the forward rotation)
template <class S>
void rotary_apply(Mat<S>& x, Index tokens_per_sample, Index heads, Index first_pos, double base,
                  RotaryTable<S>& table, bool inverse = false) {
  const Index c = x.cols();
  LVLA_CHECK(heads > 0 && c % heads == 0, "rotary_apply: width ", c, " is not divisible by ",
             heads, " heads");
  const Index dh = c / heads;
  LVLA_CHECK(dh % 2 == 0, "rotary_apply: head width ", dh, " must be even");
  LVLA_CHECK(tokens_per_sample > 0 && x.rows() % tokens_per_sample == 0, "rotary_apply: ",
             x.rows(), " rows are not a multiple of ", tokens_per_sample, " tokens per sample");
  table.prepare(first_pos, tokens_per_sample, dh, base);
  const S sign = inverse ? S(-1) : S(1);
  // rows split over the threads (element-wise: the bits do not depend on the split)
  const int threads = loop_threads(x.rows(), 3.0 * static_cast<double>(x.rows()) * static_cast<double>(c));
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1)
#endif
  for (Index r = 0; r < x.rows(); ++r) detail::rotate_row(x.data() + r * c, heads, dh, table, r % tokens_per_sample, sign);
}

/// \brief Rotates x (B*T, C) in place, row r at position positions[r] (any integers, e.g.
/// pi0's count of the valid tokens before a token); the table covers their range.
/// \param inverse  rotate by -angle (the backward pass of the forward rotation)
template <class S>
void rotary_apply_at(Mat<S>& x, Index heads, const std::vector<Index>& positions, double base, RotaryTable<S>& table,
                     bool inverse = false) {
  const Index c = x.cols();
  LVLA_CHECK(heads > 0 && c % heads == 0, "rotary_apply_at: width ", c, " is not divisible by ", heads, " heads");
  const Index dh = c / heads;
  LVLA_CHECK(dh % 2 == 0, "rotary_apply_at: head width ", dh, " must be even");
  LVLA_CHECK(static_cast<Index>(positions.size()) == x.rows(), "rotary_apply_at: ", positions.size(),
             " positions for ", x.rows(), " rows");
  if (x.rows() == 0) return;
  const auto range = std::minmax_element(positions.begin(), positions.end());
  const Index lo = *range.first, hi = *range.second;
  // a table that already covers the range is reused as it is
  if (!(table.head_dim == dh && table.base == base && table.first_pos <= lo && hi < table.first_pos + table.tokens))
    table.prepare(lo, hi - lo + 1, dh, base);
  const S sign = inverse ? S(-1) : S(1);
  const int threads = loop_threads(x.rows(), 3.0 * static_cast<double>(x.rows()) * static_cast<double>(c));
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1)
#endif
  for (Index r = 0; r < x.rows(); ++r)
    detail::rotate_row(x.data() + r * c, heads, dh, table, positions[static_cast<std::size_t>(r)] - table.first_pos, sign);
}

/// \brief rotary_apply with a one-off table (convenience; allocates).
template <class S>
void rotary_apply(Mat<S>& x, Index tokens_per_sample, Index heads, Index first_pos, double base,
                  bool inverse = false) {
  RotaryTable<S> table;
  rotary_apply(x, tokens_per_sample, heads, first_pos, base, table, inverse);
}

}  // namespace lvla
