// The auxiliary regression head of the learner (LearnerConfig::aux_weight): a linear map from
// the decoder's pooled action features (B, C) to a per-sample target (the pipeline's: where the
// objects or the TCP are), built from the library's Linear with its own parameter store and
// AdamW. It starts at zero, so the first steps train the head alone, and it is never used at
// inference. Loss: the mean over the weighted samples of the squared error per target entry.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "lvla/core/param_store.hpp"
#include "lvla/nn/linear.hpp"
#include "lvla/optim/adamw.hpp"

namespace lvla {

template <class S>
class AuxHead {
 public:
  static constexpr const char* kGroup = "aux_head";

  /// \brief A zero head of `targets` outputs on `features` inputs, trained at rate `lr`.
  AuxHead(Index targets, Index features, double lr) {
    LVLA_CHECK(targets > 0 && features > 0, "AuxHead: targets and features must be > 0, got ", targets, " and ", features);
    ParamGroupOptions o;
    o.lr = lr;
    store_.add_group(kGroup, o);
    linear_register(store_, kGroup, kGroup, features, targets, /*bias=*/true, head_);  // aux_head.weight, .bias
    store_.finalize();
    opt_ = std::make_unique<AdamW<S>>(store_);
  }
  AuxHead(const AuxHead&) = delete;
  AuxHead& operator=(const AuxHead&) = delete;

  Index targets() const { return head_.out(); }
  Index features() const { return head_.in(); }
  ParamStore<S>& store() { return store_; }
  AdamW<S>& optimizer() { return *opt_; }

  /// \brief sum_i w_i |head(f_i) - y_i|^2 / P over the samples with a target (y[i] non-null) and
  /// w_i != 0; adds k times its gradient into the head's gradients and into d_features (B, C),
  /// which must have f's shape.
  double loss_and_backward(const Mat<S>& f, const std::vector<const Vec<S>*>& y, const Vec<S>& w, S k,
                           Mat<S>& d_features) {
    const Index b = f.rows(), p = targets();
    check_shape("AuxHead: features", f.rows(), f.cols(), b, features());
    check_shape("AuxHead: d_features", d_features.rows(), d_features.cols(), b, features());
    LVLA_CHECK(static_cast<Index>(y.size()) == b && w.size() == b, "AuxHead: ", y.size(), " targets and ", w.size(),
               " weights for ", b, " samples");
    ensure_shape(pred_, b, p);
    linear_forward(head_.w, f, pred_, ws_);
    ensure_shape(dpred_, b, p);
    dpred_.setZero();
    double loss = 0;
    for (Index i = 0; i < b; ++i) {
      const Vec<S>* yi = y[static_cast<std::size_t>(i)];
      if (!yi || w[i] == S(0)) continue;
      LVLA_CHECK(yi->size() == p, "AuxHead: a target has ", yi->size(), " entries, the head predicts ", p);
      const Vec<S> r = pred_.row(i).transpose() - *yi;
      loss += static_cast<double>(w[i] * r.squaredNorm() / S(p));
      dpred_.row(i) = ((k * S(2) * w[i] / S(p)) * r).transpose();  // d(k L) / d prediction
    }
    linear_backward(head_, f, dpred_, &d_features, cache_, ctx_, ws_);
    return loss;
  }

 private:
  ParamStore<S> store_;
  Linear<S> head_;
  std::unique_ptr<AdamW<S>> opt_;
  Mat<S> pred_, dpred_;
  LinearCache<S> cache_;
  AdapterContext<S> ctx_;
  GemmWorkspace<S> ws_;
};

}  // namespace lvla
