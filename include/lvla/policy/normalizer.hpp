// State and action normalisation with statistics computed from training data and stored with
// the model: z-score ((x - mean) / std) or quantile (maps [q01, q99] to [-1, 1], as openpi's
// quantile normalisation). Dimensions with (near) zero spread are passed through unscaled.
#pragma once

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "lvla/core/enum_names.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

enum class NormalizationKind { None, ZScore, Quantile };

inline constexpr EnumName<NormalizationKind> kNormalizationNames[] = {
    {NormalizationKind::None, "none"}, {NormalizationKind::ZScore, "zscore"}, {NormalizationKind::Quantile, "quantile"}};

inline const char* normalization_name(NormalizationKind k) { return enum_name(kNormalizationNames, k, "normalization"); }
inline NormalizationKind normalization_from_name(const std::string& s) {
  return enum_from_name(kNormalizationNames, s, "normalization");
}

class Normalizer {
 public:
  Normalizer() = default;
  /// \brief Identity normaliser of `dim` features.
  explicit Normalizer(Index dim) : kind_(NormalizationKind::None), offset_(dim, 0.0), scale_(dim, 1.0) {}

  /// \brief Fits statistics on rows of `data` (N, D).
  template <class S>
  static Normalizer fit(NormalizationKind kind, const CRef<S>& data) {
    LVLA_CHECK(data.rows() > 0 && data.cols() > 0, "Normalizer::fit: data must not be empty");
    const Index n = data.rows(), d = data.cols();
    Normalizer z(d);
    z.kind_ = kind;
    for (Index j = 0; j < d; ++j) {
      std::vector<double> col(static_cast<std::size_t>(n));
      for (Index i = 0; i < n; ++i) {
        col[static_cast<std::size_t>(i)] = static_cast<double>(data(i, j));
        LVLA_CHECK(std::isfinite(col[static_cast<std::size_t>(i)]), "Normalizer::fit: value (", i, ", ", j,
                   ") is not finite");
      }
      double offset = 0.0, scale = 1.0;
      if (kind == NormalizationKind::ZScore) {
        double mean = 0.0, var = 0.0;
        for (double v : col) mean += v;
        mean /= static_cast<double>(n);
        for (double v : col) var += (v - mean) * (v - mean);
        var /= static_cast<double>(n);
        offset = mean;
        scale = std::sqrt(var);
      } else if (kind == NormalizationKind::Quantile) {
        std::sort(col.begin(), col.end());
        const double lo = quantile(col, 0.01), hi = quantile(col, 0.99);
        offset = 0.5 * (lo + hi);
        scale = 0.5 * (hi - lo);
      }
      if (!(scale > 1e-8)) scale = 1.0;  // constant feature: centre it, do not blow it up
      // what from_json would refuse must not be fitted: a checkpoint saved with it would not load
      LVLA_CHECK(std::abs(offset) <= kMaxMagnitude && scale <= kMaxMagnitude, "Normalizer::fit: feature ", j,
                 " has centre ", offset, " and spread ", scale, ", beyond +-", kMaxMagnitude,
                 "; rescale the data (e.g. to SI units)");
      z.offset_[static_cast<std::size_t>(j)] = offset;
      z.scale_[static_cast<std::size_t>(j)] = scale;
    }
    return z;
  }

  Index dim() const { return static_cast<Index>(offset_.size()); }
  /// Scale of feature `j` (its standard deviation for z-score, half the q01-q99 range for
  /// quantile, 1 for none or a constant feature).
  double scale(Index j) const {
    LVLA_CHECK(j >= 0 && j < dim(), "Normalizer::scale: feature ", j, " out of range [0, ", dim(), ")");
    return scale_[static_cast<std::size_t>(j)];
  }
  NormalizationKind kind() const { return kind_; }

  /// \brief In place: x = (x - offset) / scale, row by row.  x (N, D)
  template <class Derived>
  void normalize(Eigen::MatrixBase<Derived>& x) const {
    check_cols("Normalizer::normalize: x", x.cols(), dim());
    for (Index j = 0; j < dim(); ++j)
      x.col(j) = ((x.col(j).array() - offset_[static_cast<std::size_t>(j)]) / scale_[static_cast<std::size_t>(j)]).matrix();
  }
  /// \brief In place: x = x * scale + offset.
  template <class Derived>
  void unnormalize(Eigen::MatrixBase<Derived>& x) const {
    check_cols("Normalizer::unnormalize: x", x.cols(), dim());
    for (Index j = 0; j < dim(); ++j)
      x.col(j) = (x.col(j).array() * scale_[static_cast<std::size_t>(j)] + offset_[static_cast<std::size_t>(j)]).matrix();
  }
  template <class Derived>
  void normalize(Eigen::MatrixBase<Derived>&& x) const { normalize(x); }
  template <class Derived>
  void unnormalize(Eigen::MatrixBase<Derived>&& x) const { unnormalize(x); }

  nlohmann::json to_json() const {
    return nlohmann::json{{"kind", normalization_name(kind_)}, {"offset", offset_}, {"scale", scale_}};
  }
  static constexpr double kMaxMagnitude = 1e6;  ///< largest |offset| and scale a file may hold
  static constexpr double kMinScale = 1e-9;      ///< smallest scale a file may hold
  static Normalizer from_json(const nlohmann::json& j) {
    LVLA_CHECK(j.is_object() && j.contains("kind") && j.contains("offset") && j.contains("scale") &&
                   j["kind"].is_string() && j["offset"].is_array() && j["scale"].is_array(),
               "Normalizer: JSON must hold kind (a string), offset and scale (arrays of numbers)");
    Normalizer z;
    z.kind_ = normalization_from_name(j.at("kind").get<std::string>());
    for (const auto& v : j["offset"]) LVLA_CHECK(v.is_number(), "Normalizer: offsets must be numbers");
    for (const auto& v : j["scale"]) LVLA_CHECK(v.is_number(), "Normalizer: scales must be numbers");
    z.offset_ = j.at("offset").get<std::vector<double>>();
    z.scale_ = j.at("scale").get<std::vector<double>>();
    LVLA_CHECK(z.offset_.size() == z.scale_.size(), "Normalizer: offset and scale differ in size");
    // Bounds that keep (x - offset) / scale finite in float for any physical state or action.
    for (double o : z.offset_)
      LVLA_CHECK(std::isfinite(o) && std::abs(o) <= kMaxMagnitude, "Normalizer: offsets must be finite and within +-",
                 kMaxMagnitude, ", got ", o);
    for (double s : z.scale_)
      LVLA_CHECK(std::isfinite(s) && s >= kMinScale && s <= kMaxMagnitude, "Normalizer: scales must be in [", kMinScale,
                 ", ", kMaxMagnitude, "], got ", s);
    return z;
  }

 private:
  static double quantile(const std::vector<double>& sorted, double q) {
    const double pos = q * static_cast<double>(sorted.size() - 1);
    const std::size_t lo = static_cast<std::size_t>(pos);
    const std::size_t hi = std::min(lo + 1, sorted.size() - 1);
    const double f = pos - static_cast<double>(lo);
    return sorted[lo] * (1.0 - f) + sorted[hi] * f;
  }
  NormalizationKind kind_ = NormalizationKind::None;
  std::vector<double> offset_, scale_;
};

}  // namespace lvla
