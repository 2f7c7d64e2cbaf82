// Attention masks: the prefix-LM block mask of pi0 / big_vision built from per-token
// autoregressive flags, and helpers for padding.
//
// The cumsum rule: with c = cumsum(ar_flags), query i may attend key j iff c[j] <= c[i]. A block
// of tokens with flag 0 after a token with flag 1 forms one bidirectional group that sees all
// earlier groups. pi0 uses flags 0 for the prefix (image + language), 1 for the state token,
// 1 for the first action token and 0 for the rest of the chunk.
#pragma once

#include <Eigen/Core>

#include <vector>

#include "lvla/core/tensor.hpp"

namespace lvla {

/// 1 = the query row may attend the key column, 0 = masked.
using Mask = Eigen::Matrix<unsigned char, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// \brief (T, T) mask from per-token autoregressive flags by the cumsum rule.
/// \param valid optional per-token validity (padding); invalid tokens neither attend nor are attended.
inline Mask make_prefix_lm_mask(const std::vector<int>& ar_flags,
                                const std::vector<unsigned char>* valid = nullptr) {
  const Index t = static_cast<Index>(ar_flags.size());
  LVLA_CHECK(t > 0, "make_prefix_lm_mask: ar_flags must not be empty");
  LVLA_CHECK(!valid || static_cast<Index>(valid->size()) == t, "make_prefix_lm_mask: valid has ",
             valid ? valid->size() : 0, " entries, ar_flags has ", t);
  std::vector<long> c(static_cast<std::size_t>(t));
  long run = 0;
  for (Index i = 0; i < t; ++i) {
    const int f = ar_flags[static_cast<std::size_t>(i)];
    LVLA_CHECK(f == 0 || f == 1, "make_prefix_lm_mask: ar_flags[", i, "] must be 0 or 1, got ", f);
    run += f;
    c[static_cast<std::size_t>(i)] = run;
  }
  Mask m(t, t);
  for (Index i = 0; i < t; ++i)
    for (Index j = 0; j < t; ++j) {
      bool ok = c[static_cast<std::size_t>(j)] <= c[static_cast<std::size_t>(i)];
      if (valid) ok = ok && (*valid)[static_cast<std::size_t>(i)] && (*valid)[static_cast<std::size_t>(j)];
      m(i, j) = ok ? 1 : 0;
    }
  return m;
}

/// \brief Full (bidirectional) mask of shape (rows, cols).
inline Mask make_full_mask(Index rows, Index cols) {
  LVLA_CHECK(rows >= 0 && cols >= 0, "make_full_mask: sizes must be >= 0, got (", rows, ", ", cols, ")");
  return Mask::Ones(rows, cols);
}

/// \brief Causal (T, T) mask: query i attends keys 0..i.
inline Mask make_causal_mask(Index t) {
  LVLA_CHECK(t >= 0, "make_causal_mask: size must be >= 0, got ", t);
  Mask m = Mask::Zero(t, t);
  for (Index i = 0; i < t; ++i)
    for (Index j = 0; j <= i; ++j) m(i, j) = 1;
  return m;
}

}  // namespace lvla
