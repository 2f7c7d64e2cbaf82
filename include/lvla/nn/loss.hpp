// Mean-squared error with per-sample weights, the building block of the masked new / replay
// objective (paper eqs. 11-14): sample b's loss is mean over its rows and columns of
// (pred - target)^2, and the total is sum_b w_b * loss_b.
#pragma once

#include "lvla/core/tensor.hpp"

#include <cmath>

namespace lvla {

/// \brief Weighted MSE.  pred, target (B*R, D) with R rows per sample; weights (B).
/// \param per_sample  optional output (B): each sample's unweighted mean squared error
/// \param dpred       optional output (B*R, D): dL/dpred (overwritten)
/// \return sum_b weights[b] * mean((pred_b - target_b)^2)
template <class S>
S mse_loss(const CRef<S>& pred, const CRef<S>& target, const Vec<S>& weights, Vec<S>* per_sample,
           Mat<S>* dpred) {
  check_shape("mse_loss: target", target.rows(), target.cols(), pred.rows(), pred.cols());
  const Index b = weights.size();
  LVLA_CHECK(b > 0 && pred.rows() % b == 0, "mse_loss: ", pred.rows(), " rows do not split into ", b,
             " samples");
  LVLA_CHECK(pred.rows() > 0 && pred.cols() > 0, "mse_loss: pred has shape (", pred.rows(), ", ", pred.cols(),
             "); the mean of an empty prediction is undefined");
  const Index r = pred.rows() / b;
  const S count = S(r * pred.cols());
  if (per_sample) ensure_size(*per_sample, b);
  if (dpred) ensure_shape(*dpred, pred.rows(), pred.cols());
  S total = S(0);
  for (Index s = 0; s < b; ++s) {
    LVLA_CHECK(std::isfinite(static_cast<double>(weights[s])), "mse_loss: weight ", s, " is not finite");
    const S l = (pred.middleRows(s * r, r) - target.middleRows(s * r, r)).squaredNorm() / count;
    if (per_sample) (*per_sample)[s] = l;
    total += weights[s] * l;
    if (dpred)
      dpred->middleRows(s * r, r) = (S(2) * weights[s] / count) *
                                    (pred.middleRows(s * r, r) - target.middleRows(s * r, r));
  }
  return total;
}

}  // namespace lvla
