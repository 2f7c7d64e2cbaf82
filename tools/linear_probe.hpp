// Linear probes: how well a fixed feature map predicts a quantity, by ridge regression on held-out
// samples. lvla_position_probe uses it to ask whether the frozen prefix features h_pre hold the
// objects' positions (and to what precision) before blaming the action decoder for a grasp that
// lands beside the cube.
//
// The fit is the dual (kernel) form of ridge regression with a linear kernel, so it costs
// O(n^2 d + n^3) for n training samples of d features and suits d >> n (a flattened set of
// prefix tokens: 64 x 128 = 8192 features from a few hundred images):
//   centre X and Y on the training means, K = Xc Xc^T, A = (K + lambda I)^-1 Yc,
//   prediction for x: mean_Y + (x - mean_X) Xc^T A      (= the primal W = Xc^T A).
// lambda is chosen from a grid (relative to the mean of diag K, so the grid does not depend on the
// features' scale) by the error on a validation split; the chosen lambda is then refitted on
// training and validation together. See docs/metrics.md ("Linear probes").
#pragma once

#include <cmath>
#include <limits>
#include <vector>

#include <Eigen/Cholesky>

#include "lvla/core/error.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief A ridge regression fitted in its dual form (see the file comment).
class RidgeProbe {
 public:
  /// \brief Fits Y (n, k) from X (n, d) with penalty lambda > 0 on the centred data.
  /// \throws lvla::Error on empty or mismatched inputs, a non-positive or non-finite lambda, or
  /// non-finite entries.
  void fit(const Mat<double>& X, const Mat<double>& Y, double lambda) {
    LVLA_CHECK(X.rows() >= 2 && X.cols() > 0, "RidgeProbe::fit: need at least 2 samples of at least 1 feature, got (",
               X.rows(), ", ", X.cols(), ")");
    LVLA_CHECK(Y.rows() == X.rows() && Y.cols() > 0, "RidgeProbe::fit: Y has ", Y.rows(), " rows and ", Y.cols(),
               " columns, expected ", X.rows(), " rows and at least 1 column");
    LVLA_CHECK(std::isfinite(lambda) && lambda > 0, "RidgeProbe::fit: lambda must be finite and > 0, got ", lambda);
    LVLA_CHECK(X.allFinite() && Y.allFinite(), "RidgeProbe::fit: X and Y must be finite");
    mean_x_ = X.colwise().mean();
    mean_y_ = Y.colwise().mean();
    Xc_ = X.rowwise() - mean_x_;
    Mat<double> K = Xc_ * Xc_.transpose();
    K.diagonal().array() += lambda;
    Eigen::LDLT<Mat<double>> ldlt(K);
    LVLA_CHECK(ldlt.info() == Eigen::Success, "RidgeProbe::fit: the regularised Gram matrix could not be factorised");
    A_ = ldlt.solve(Mat<double>(Y.rowwise() - mean_y_));
    lambda_ = lambda;
  }

  /// \brief Predictions (m, k) for X (m, d).
  Mat<double> predict(const Mat<double>& X) const {
    LVLA_CHECK(fitted(), "RidgeProbe::predict: fit first");
    LVLA_CHECK(X.cols() == Xc_.cols(), "RidgeProbe::predict: X has ", X.cols(), " features, the probe was fitted on ",
               Xc_.cols());
    Mat<double> P = ((X.rowwise() - mean_x_) * Xc_.transpose()) * A_;
    P.rowwise() += mean_y_;
    return P;
  }

  /// \brief The primal weights W (d, k): predict(X) = mean_Y + (X - mean_X) W.
  Mat<double> weights() const {
    LVLA_CHECK(fitted(), "RidgeProbe::weights: fit first");
    return Xc_.transpose() * A_;
  }

  bool fitted() const { return A_.size() > 0; }
  double lambda() const { return lambda_; }

 private:
  Eigen::RowVectorXd mean_x_, mean_y_;
  Mat<double> Xc_, A_;
  double lambda_ = 0;
};

/// \brief Mean over samples of the squared error summed over the columns of a group: with
/// `group` = 2 and columns (x0, y0, x1, y1, ...) entry j is the mean squared Euclidean error of
/// point j. Returns a (k / group) vector.
inline Vec<double> grouped_mse(const Mat<double>& pred, const Mat<double>& truth, Index group = 1) {
  LVLA_CHECK(pred.rows() == truth.rows() && pred.cols() == truth.cols() && pred.rows() > 0,
             "grouped_mse: shapes differ or are empty: (", pred.rows(), ", ", pred.cols(), ") vs (", truth.rows(), ", ",
             truth.cols(), ")");
  LVLA_CHECK(group > 0 && truth.cols() % group == 0, "grouped_mse: ", truth.cols(), " columns do not split into groups of ",
             group);
  const Mat<double> sq = (pred - truth).array().square().matrix();
  Vec<double> out(truth.cols() / group);
  for (Index j = 0; j < out.size(); ++j)
    out[j] = sq.middleCols(j * group, group).sum() / static_cast<double>(truth.rows());
  return out;
}

/// \brief Result of fit_ridge_probe.
struct ProbeResult {
  RidgeProbe probe;      ///< refitted on training + validation samples with the chosen lambda
  double lambda = 0;     ///< the chosen penalty (absolute)
  double lambda_rel = 0; ///< ... relative to the mean of diag K on the training split
  Mat<double> test_pred; ///< (n_test, k) predictions for the test split
};

/// \brief Chooses lambda = s * mean(diag K) over s in `grid` by the validation split's summed
/// squared error, refits on training + validation and predicts the test split. Rows of X / Y are
/// assigned to splits by `split` (0 train, 1 validation, 2 test).
/// \throws lvla::Error when a split is too small (training and validation at least 2 rows each,
/// test at least 1), the grid is empty or not positive, or the shapes differ.
inline ProbeResult fit_ridge_probe(const Mat<double>& X, const Mat<double>& Y, const std::vector<int>& split,
                                   const std::vector<double>& grid = {1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0}) {
  LVLA_CHECK(X.rows() == Y.rows() && static_cast<Index>(split.size()) == X.rows(), "fit_ridge_probe: X has ", X.rows(),
             " rows, Y ", Y.rows(), ", split ", split.size(), "; they must agree");
  LVLA_CHECK(!grid.empty(), "fit_ridge_probe: the lambda grid is empty");
  std::vector<Index> rows[3];
  for (std::size_t i = 0; i < split.size(); ++i) {
    LVLA_CHECK(split[i] >= 0 && split[i] <= 2, "fit_ridge_probe: split entries must be 0, 1 or 2, got ", split[i]);
    rows[split[i]].push_back(static_cast<Index>(i));
  }
  LVLA_CHECK(rows[0].size() >= 2 && rows[1].size() >= 2 && !rows[2].empty(), "fit_ridge_probe: need at least 2 training, 2 "
             "validation and 1 test rows, got ", rows[0].size(), ", ", rows[1].size(), ", ", rows[2].size());
  auto take = [](const Mat<double>& M, const std::vector<Index>& r) {
    Mat<double> out(static_cast<Index>(r.size()), M.cols());
    for (std::size_t i = 0; i < r.size(); ++i) out.row(static_cast<Index>(i)) = M.row(r[i]);
    return out;
  };
  const Mat<double> Xtr = take(X, rows[0]), Ytr = take(Y, rows[0]), Xva = take(X, rows[1]), Yva = take(Y, rows[1]);
  const Mat<double> Xtr_c = Xtr.rowwise() - Xtr.colwise().mean();
  const double scale = std::max(Xtr_c.rowwise().squaredNorm().mean(), std::numeric_limits<double>::min());
  ProbeResult res;
  double best = std::numeric_limits<double>::infinity();
  for (double s : grid) {
    LVLA_CHECK(std::isfinite(s) && s > 0, "fit_ridge_probe: lambda grid values must be finite and > 0, got ", s);
    RidgeProbe p;
    p.fit(Xtr, Ytr, s * scale);
    const double err = (p.predict(Xva) - Yva).squaredNorm();
    if (err < best) {
      best = err;
      res.lambda_rel = s;
      res.lambda = s * scale;
    }
  }
  std::vector<Index> trva = rows[0];
  trva.insert(trva.end(), rows[1].begin(), rows[1].end());
  res.probe.fit(take(X, trva), take(Y, trva), res.lambda);
  res.test_pred = res.probe.predict(take(X, rows[2]));
  return res;
}

/// \brief A random split of n samples into training, validation and test (split labels 0, 1, 2 in
/// fit_ridge_probe's convention): the first 60 % of a random permutation train, the next 20 %
/// validate, the rest test.
inline std::vector<int> three_way_split(std::size_t n, Rng& rng) {
  std::vector<std::size_t> perm(n);
  for (std::size_t i = 0; i < n; ++i) perm[i] = i;
  rng.shuffle(perm);
  std::vector<int> split(n);
  for (std::size_t i = 0; i < n; ++i) {
    const double q = static_cast<double>(i) / static_cast<double>(n);
    split[perm[i]] = q < 0.6 ? 0 : (q < 0.8 ? 1 : 2);
  }
  return split;
}

/// \brief One-hot rows (n, classes) of labels in [0, classes).
/// \throws lvla::Error for fewer than 2 classes or a label out of range.
inline Mat<double> one_hot(const std::vector<int>& labels, int classes) {
  LVLA_CHECK(classes >= 2, "one_hot: need at least 2 classes, got ", classes);
  Mat<double> Y = Mat<double>::Zero(static_cast<Index>(labels.size()), classes);
  for (std::size_t i = 0; i < labels.size(); ++i) {
    LVLA_CHECK(labels[i] >= 0 && labels[i] < classes, "one_hot: label ", labels[i], " of row ", i, " is not in [0, ",
               classes, ")");
    Y(static_cast<Index>(i), labels[i]) = 1.0;
  }
  return Y;
}

/// \brief Share of the total variance of X (n, d) that the class means explain: sum over classes
/// of n_c |mean_c - mean|^2 over sum over rows of |x_i - mean|^2 (between-class over total; 0 when
/// every class has the same mean, 1 when the rows of each class coincide; 0 for constant X).
/// \throws lvla::Error when labels and rows differ in number or a label is out of range.
inline double class_variance_share(const Mat<double>& X, const std::vector<int>& labels, int classes) {
  LVLA_CHECK(X.rows() > 0 && static_cast<Index>(labels.size()) == X.rows(), "class_variance_share: ", labels.size(),
             " labels for ", X.rows(), " rows");
  LVLA_CHECK(classes >= 1, "class_variance_share: need at least 1 class, got ", classes);
  const Eigen::RowVectorXd mean = X.colwise().mean();
  Mat<double> sums = Mat<double>::Zero(classes, X.cols());
  std::vector<double> count(static_cast<std::size_t>(classes), 0.0);
  for (Index i = 0; i < X.rows(); ++i) {
    const int c = labels[static_cast<std::size_t>(i)];
    LVLA_CHECK(c >= 0 && c < classes, "class_variance_share: label ", c, " of row ", i, " is not in [0, ", classes, ")");
    sums.row(c) += X.row(i);
    count[static_cast<std::size_t>(c)] += 1;
  }
  double between = 0;
  for (int c = 0; c < classes; ++c) {
    const double n = count[static_cast<std::size_t>(c)];
    if (n > 0) between += n * (sums.row(c) / n - mean).squaredNorm();
  }
  const double total = (X.rowwise() - mean).squaredNorm();
  return total > 0 ? between / total : 0.0;
}

}  // namespace lvla
