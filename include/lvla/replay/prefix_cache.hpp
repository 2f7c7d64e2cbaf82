// Prefix-cache entries: the cached tuple of LifelongVLA eq. 8, (stopgrad(h_pre), s, y), plus, in
// our design, the prefix validity mask and the pooled frozen context c of the gate (eq. 5).
//
// h_pre can be stored in full precision (F32 / F64), in bfloat16 (round to nearest even) or in
// int8 with one symmetric scale per token (both beyond the paper; decode() converts back to S).
// An entry stores no images, instruction tokens, suffix tokens, diffusion time or noise: the
// replay step draws fresh (tau', eps') and recomputes the suffix with the current model (eq. 9).
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "lvla/core/enum_names.hpp"
#include "lvla/core/error.hpp"
#include "lvla/io/safetensors.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief Storage precision of the cached prefix tokens h_pre.
enum class CachePrecision {
  F32,   ///< 4 bytes per value (the default for float models)
  F64,   ///< 8 bytes per value (the default for double models: lossless)
  BF16,  ///< 2 bytes per value, round to nearest even; relative error <= 2^-8 per value
  INT8,  ///< 1 byte per value + one F32 scale per token: q = round(x / s), s = max|x_t| / 127
};

inline constexpr EnumName<CachePrecision> kCachePrecisionNames[] = {
    {CachePrecision::F32, "F32"}, {CachePrecision::F64, "F64"}, {CachePrecision::BF16, "BF16"}, {CachePrecision::INT8, "INT8"}};

/// \brief Name of a precision as written in files ("F32", "F64", "BF16", "INT8").
inline const char* cache_precision_name(CachePrecision p) { return enum_name(kCachePrecisionNames, p, "cache precision"); }

/// \brief Parses a precision name; throws lvla::Error naming the known ones.
inline CachePrecision cache_precision_from_name(const std::string& name) {
  return enum_from_name(kCachePrecisionNames, name, "cache precision");
}

/// \brief The lossless precision of scalar S: F32 for float, F64 for double.
template <class S>
constexpr CachePrecision native_cache_precision() {
  return std::is_same<S, float>::value ? CachePrecision::F32 : CachePrecision::F64;
}

/// \brief Bytes per stored value of h_pre (the INT8 per-token scales come on top).
inline std::size_t cache_precision_value_bytes(CachePrecision p) {
  switch (p) {
    case CachePrecision::F32: return 4;
    case CachePrecision::F64: return 8;
    case CachePrecision::BF16: return 2;
    case CachePrecision::INT8: return 1;
  }
  throw Error(detail::cat("cache_precision_value_bytes: invalid CachePrecision value ",
                          static_cast<int>(p)));
}

/// \brief A (rows, cols) token matrix in a storage precision: the encoded form of h_pre.
struct StoredTokens {
  CachePrecision precision = CachePrecision::F32;
  Index rows = 0;                   ///< T_pre
  Index cols = 0;                   ///< C
  std::vector<std::uint8_t> data;   ///< (rows * cols * value_bytes) little-endian, row-major
  std::vector<float> scale;         ///< (rows) INT8 only: per-token scale; empty otherwise

  /// \brief Payload bytes: the encoded values plus, for INT8, 4 bytes of scale per token.
  std::size_t bytes() const { return data.size() + scale.size() * sizeof(float); }
};

/// \brief Encodes a (T, C) matrix in `precision`. Every value must be finite, and within +-1e38
/// for the float-based precisions (F32, BF16, INT8's float scale), where it would become inf.
/// \param what  how errors name the argument
template <class S>
StoredTokens encode_tokens(CRef<S> x, CachePrecision precision, const char* what = "encode_tokens") {
  const double limit = precision == CachePrecision::F64 ? std::numeric_limits<double>::max() : 1e38;
  for (Index i = 0; i < x.rows(); ++i)
    for (Index j = 0; j < x.cols(); ++j) {
      const double v = static_cast<double>(x(i, j));
      LVLA_CHECK(std::isfinite(v), what, ": value (", i, ", ", j, ") is not finite (", x(i, j),
                 "); a cache entry must hold finite tokens");
      LVLA_CHECK(std::fabs(v) <= limit, what, ": value (", i, ", ", j, ") is ", v, ", beyond the range of ",
                 cache_precision_name(precision), " (+-1e38)");
    }
  StoredTokens out;
  out.precision = precision;
  out.rows = x.rows();
  out.cols = x.cols();
  const std::size_t n = static_cast<std::size_t>(x.rows() * x.cols());
  out.data.resize(n * cache_precision_value_bytes(precision));
  if (n == 0) return out;
  switch (precision) {
    case CachePrecision::F32:
    case CachePrecision::F64:
    case CachePrecision::BF16: {
      const Dtype dt = precision == CachePrecision::F32   ? Dtype::F32
                       : precision == CachePrecision::F64 ? Dtype::F64
                                                          : Dtype::BF16;
      // CRef may have an outer stride; copy rows so the encoder sees contiguous values.
      const std::size_t vb = cache_precision_value_bytes(precision);
      const std::size_t c = static_cast<std::size_t>(x.cols());
      std::vector<S> row(c);
      for (Index i = 0; i < x.rows(); ++i) {
        for (Index j = 0; j < x.cols(); ++j) row[static_cast<std::size_t>(j)] = x(i, j);
        detail::encode_values(row.data(), c, dt, out.data.data() + static_cast<std::size_t>(i) * c * vb,
                              what);
      }
      return out;
    }
    case CachePrecision::INT8: {
      out.scale.resize(static_cast<std::size_t>(x.rows()));
      for (Index i = 0; i < x.rows(); ++i) {
        double amax = 0.0;
        for (Index j = 0; j < x.cols(); ++j)
          amax = std::fmax(amax, std::fabs(static_cast<double>(x(i, j))));
        const float s = static_cast<float>(amax / 127.0);
        out.scale[static_cast<std::size_t>(i)] = s;
        for (Index j = 0; j < x.cols(); ++j) {
          double q = s > 0.0f ? std::nearbyint(static_cast<double>(x(i, j)) / static_cast<double>(s)) : 0.0;
          q = std::fmin(127.0, std::fmax(-127.0, q));
          const std::int8_t b = static_cast<std::int8_t>(q);
          std::memcpy(&out.data[static_cast<std::size_t>(i * x.cols() + j)], &b, 1);
        }
      }
      return out;
    }
  }
  throw Error(detail::cat(what, ": invalid CachePrecision value ", static_cast<int>(precision)));
}

/// \brief Decodes stored tokens into `out` (resized to (rows, cols)).
template <class S>
void decode_tokens(const StoredTokens& t, Mat<S>& out) {
  const std::size_t n = static_cast<std::size_t>(t.rows * t.cols);
  LVLA_CHECK(t.rows >= 0 && t.cols >= 0 && t.data.size() == n * cache_precision_value_bytes(t.precision),
             "decode_tokens: ", t.data.size(), " bytes do not match (", t.rows, ", ", t.cols,
             ") x ", cache_precision_name(t.precision));
  ensure_shape(out, t.rows, t.cols);
  if (n == 0) return;
  switch (t.precision) {
    case CachePrecision::F32:
      detail::decode_values(t.data.data(), n, Dtype::F32, out.data(), "decode_tokens");
      return;
    case CachePrecision::F64:
      detail::decode_values(t.data.data(), n, Dtype::F64, out.data(), "decode_tokens");
      return;
    case CachePrecision::BF16:
      detail::decode_values(t.data.data(), n, Dtype::BF16, out.data(), "decode_tokens");
      return;
    case CachePrecision::INT8: {
      LVLA_CHECK(t.scale.size() == static_cast<std::size_t>(t.rows), "decode_tokens: INT8 tokens need ",
                 t.rows, " scales, got ", t.scale.size());
      for (Index i = 0; i < t.rows; ++i) {
        const double s = static_cast<double>(t.scale[static_cast<std::size_t>(i)]);
        for (Index j = 0; j < t.cols; ++j) {
          std::int8_t b;
          std::memcpy(&b, &t.data[static_cast<std::size_t>(i * t.cols + j)], 1);
          out(i, j) = static_cast<S>(s * static_cast<double>(b));
        }
      }
      return;
    }
  }
  throw Error(detail::cat("decode_tokens: invalid CachePrecision value ", static_cast<int>(t.precision)));
}

/// \brief The shape of a prefix-cache entry; every entry of one buffer has the same.
struct PrefixCacheShape {
  Index prefix_len = 0;     ///< T_pre
  Index width = 0;          ///< C
  Index state_dim = 0;      ///< Ds
  Index horizon = 0;        ///< H (action chunk length)
  Index action_dim = 0;     ///< A
  Index context_dim = 0;    ///< Dc
  CachePrecision precision = CachePrecision::F32;

  bool operator==(const PrefixCacheShape& o) const {
    return prefix_len == o.prefix_len && width == o.width && state_dim == o.state_dim &&
           horizon == o.horizon && action_dim == o.action_dim && context_dim == o.context_dim &&
           precision == o.precision;
  }
  bool operator!=(const PrefixCacheShape& o) const { return !(*this == o); }
  std::string to_string() const {
    return detail::cat("{h_pre (", prefix_len, ", ", width, ") ", cache_precision_name(precision),
                       ", state (", state_dim, "), actions (", horizon, ", ", action_dim,
                       "), context (", context_dim, ")}");
  }
};

/// \brief One cached replay sample (eq. 8): detached prefix tokens and compact supervision.
///
/// `task_id` is bookkeeping for per-task metrics and memory accounting only: the policy never
/// sees it (task identity is unavailable at test time in the LifelongVLA protocol).
/// Build entries with make_prefix_cache_entry(), which validates every shape.
template <class S>
struct PrefixCacheEntry {
  StoredTokens h_pre;                     ///< (T_pre, C) stopgrad prefix tokens, encoded
  std::vector<std::uint8_t> prefix_mask;  ///< (T_pre) 1 = real token, 0 = padding
  Vec<S> state;                           ///< (Ds) robot state s
  Mat<S> actions;                         ///< (H, A) clean action chunk y
  Vec<S> context;                         ///< (Dc) pooled frozen-prefix context c of the gate
  std::int64_t task_id = 0;               ///< task the sample came from (never an input)

  PrefixCacheShape shape() const {
    return PrefixCacheShape{h_pre.rows, h_pre.cols, state.size(), actions.rows(),
                            actions.cols(), context.size(), h_pre.precision};
  }

  /// \brief Decoded h_pre (T_pre, C) in S (exact for F32/F64 into a wide enough S).
  Mat<S> decode_h_pre() const {
    Mat<S> out;
    decode_tokens(h_pre, out);
    return out;
  }
  /// \brief Decodes h_pre into `out` (resized only when its shape differs).
  void decode_h_pre(Mat<S>& out) const { decode_tokens(h_pre, out); }

  /// \brief Payload bytes a deployment stores for this entry: h_pre values in their precision,
  /// the INT8 scales (4 bytes per token), the mask (1 byte per token), and state, actions and
  /// context at sizeof(S) per value. Not counted: the task id (bookkeeping), shape fields and
  /// std::vector / Eigen object headers.
  std::size_t bytes() const {
    return h_pre.bytes() + prefix_mask.size() +
           sizeof(S) * static_cast<std::size_t>(state.size() + actions.size() + context.size());
  }
};

/// \brief Builds a validated prefix-cache entry.
/// \param h_pre     (T_pre, C) prefix tokens of the frozen/current encoder (copied, detached)
/// \param mask      (T_pre) 1 for real tokens, 0 for padding; every value 0 or 1, at least one 1
/// \param state     (Ds) robot state
/// \param actions   (H, A) action chunk
/// \param context   (Dc) pooled frozen context (may be empty, Dc = 0, when no gate is used)
/// \param task_id   >= 0
template <class S>
PrefixCacheEntry<S> make_prefix_cache_entry(CRef<S> h_pre, const std::vector<std::uint8_t>& mask,
                                            CVecRef<S> state, CRef<S> actions, CVecRef<S> context,
                                            std::int64_t task_id,
                                            CachePrecision precision = native_cache_precision<S>()) {
  LVLA_CHECK(h_pre.rows() > 0 && h_pre.cols() > 0,
             "make_prefix_cache_entry: h_pre must be non-empty (T_pre, C), got (", h_pre.rows(),
             ", ", h_pre.cols(), ")");
  LVLA_CHECK(static_cast<Index>(mask.size()) == h_pre.rows(),
             "make_prefix_cache_entry: mask must have T_pre = ", h_pre.rows(), " entries, got ",
             mask.size());
  bool any = false;
  for (std::size_t i = 0; i < mask.size(); ++i) {
    LVLA_CHECK(mask[i] <= 1, "make_prefix_cache_entry: mask[", i, "] must be 0 or 1, got ",
               static_cast<int>(mask[i]));
    any = any || mask[i] == 1;
  }
  LVLA_CHECK(any, "make_prefix_cache_entry: mask marks every token as padding");
  LVLA_CHECK(state.size() > 0, "make_prefix_cache_entry: state must be non-empty (Ds > 0)");
  LVLA_CHECK(actions.rows() > 0 && actions.cols() > 0,
             "make_prefix_cache_entry: actions must be non-empty (H, A), got (", actions.rows(),
             ", ", actions.cols(), ")");
  LVLA_CHECK(task_id >= 0, "make_prefix_cache_entry: task_id must be >= 0, got ", task_id);
  for (Index i = 0; i < state.size(); ++i)
    LVLA_CHECK(std::isfinite(static_cast<double>(state(i))), "make_prefix_cache_entry: state(", i,
               ") is not finite");
  for (Index i = 0; i < actions.rows(); ++i)
    for (Index j = 0; j < actions.cols(); ++j)
      LVLA_CHECK(std::isfinite(static_cast<double>(actions(i, j))),
                 "make_prefix_cache_entry: actions(", i, ", ", j, ") is not finite");
  for (Index i = 0; i < context.size(); ++i)
    LVLA_CHECK(std::isfinite(static_cast<double>(context(i))), "make_prefix_cache_entry: context(",
               i, ") is not finite");
  PrefixCacheEntry<S> e;
  e.h_pre = encode_tokens<S>(h_pre, precision, "make_prefix_cache_entry: h_pre");
  e.prefix_mask = mask;
  e.state = state;
  e.actions = actions;
  e.context = context;
  e.task_id = task_id;
  return e;
}

}  // namespace lvla
