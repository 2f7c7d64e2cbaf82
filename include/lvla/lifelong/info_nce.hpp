// The InfoNCE anchor of the Info-VLA baseline: contrastive agreement between the student's and
// the teacher's pooled action features of the same replay samples. For every replay row k the
// positive is the teacher's feature of the same sample, the negatives the teacher's features of
// the other replay rows, with cosine similarity over a temperature tau:
//   L = -(1/n) sum_k log softmax_j(cos(s_k, t_j) / tau)[k].
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include "lvla/core/error.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief The InfoNCE loss over rows `rows` of the student features `fs` (B, C) against the
/// teacher's `ft` (B, C); writes `weight` times dL/d(fs) into `d_features` (B, C; zero on the
/// other rows). The teacher gets no gradient.
template <class S>
double info_nce_loss(const Mat<S>& fs, const Mat<S>& ft, const std::vector<Index>& rows, double tau, S weight,
                     Mat<S>& d_features) {
  check_shape("info_nce_loss: teacher features", ft.rows(), ft.cols(), fs.rows(), fs.cols());
  LVLA_CHECK(tau > 0, "info_nce_loss: the temperature must be > 0, got ", tau);
  const Index n = static_cast<Index>(rows.size()), c = fs.cols();
  d_features = Mat<S>::Zero(fs.rows(), c);
  std::vector<Vec<S>> zs(static_cast<std::size_t>(n)), zt(static_cast<std::size_t>(n));
  std::vector<S> ns(static_cast<std::size_t>(n));
  for (Index k = 0; k < n; ++k) {
    const Index r = rows[static_cast<std::size_t>(k)];
    LVLA_CHECK(r >= 0 && r < fs.rows(), "info_nce_loss: row ", r, " outside the ", fs.rows(), " samples");
    const Vec<S> s = fs.row(r).transpose();
    const Vec<S> t = ft.row(r).transpose();
    ns[static_cast<std::size_t>(k)] = std::max(s.norm(), S(1e-8));
    zs[static_cast<std::size_t>(k)] = s / ns[static_cast<std::size_t>(k)];
    zt[static_cast<std::size_t>(k)] = t / std::max(t.norm(), S(1e-8));
  }
  double loss = 0;
  for (Index k = 0; k < n; ++k) {
    std::vector<double> logits(static_cast<std::size_t>(n));
    double mx = -1e300;
    for (Index j = 0; j < n; ++j) {
      logits[static_cast<std::size_t>(j)] =
          static_cast<double>(zs[static_cast<std::size_t>(k)].dot(zt[static_cast<std::size_t>(j)])) / tau;
      mx = std::max(mx, logits[static_cast<std::size_t>(j)]);
    }
    double sum = 0;
    for (double& l : logits) sum += std::exp(l - mx);
    loss += -(logits[static_cast<std::size_t>(k)] - mx - std::log(sum)) / static_cast<double>(n);
    // d loss_k / d zs_k = (sum_j p_j zt_j - zt_k) / tau / n
    Vec<S> dz = Vec<S>::Zero(c);
    for (Index j = 0; j < n; ++j) {
      const double pj = std::exp(logits[static_cast<std::size_t>(j)] - mx) / sum;
      dz += static_cast<S>(pj) * zt[static_cast<std::size_t>(j)];
    }
    dz = (dz - zt[static_cast<std::size_t>(k)]) / static_cast<S>(tau * static_cast<double>(n));
    // through the normalisation z = s / |s|
    const Vec<S>& z = zs[static_cast<std::size_t>(k)];
    const Vec<S> ds = (dz - z * z.dot(dz)) / ns[static_cast<std::size_t>(k)];
    d_features.row(rows[static_cast<std::size_t>(k)]) = weight * ds.transpose();
  }
  return loss;
}

}  // namespace lvla
