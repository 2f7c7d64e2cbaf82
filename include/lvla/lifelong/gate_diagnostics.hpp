// What a dual-LoRA learner's gate does (member definitions of PolicyLearner): the mean alpha
// per sample of the last training step with its replay mask, the mean alpha per remembered task
// on the prefix cache's frozen contexts, and the alpha of one observation. A task-aware gate
// gives the task just learned a low alpha (short-term pathway) and the older ones a high one.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "lvla/lifelong/learner.hpp"

namespace lvla {

template <class S>
std::vector<std::pair<double, bool>> PolicyLearner<S>::last_step_alphas() {
  std::vector<std::pair<double, bool>> out;
  AdapterSet<S>* ad = policy_->adapters();
  if (!ad || !ad->gate()) return out;
  for (std::size_t i = 0; i < step_alphas_.size() && i < batch_.size(); ++i) out.emplace_back(step_alphas_[i], batch_[i].replay);
  return out;
}

template <class S>
std::map<std::int64_t, double> PolicyLearner<S>::gate_alpha_by_task() {
  std::map<std::int64_t, double> out;
  AdapterSet<S>* ad = policy_->adapters();
  const ReservoirBuffer<PrefixCacheEntry<S>>& cache = memory_.prefix_cache();
  if (!ad || !ad->gate() || method_.replay != ReplayKind::Prefix || cache.size() == 0) return out;
  const Index n = static_cast<Index>(cache.size());
  Mat<S> c(n, ad->gate()->config().context_dim);
  for (Index i = 0; i < n; ++i) c.row(i) = cache[static_cast<std::size_t>(i)].context.transpose();
  const Mat<S> alpha = ad->gate()->alpha(c);
  std::map<std::int64_t, std::size_t> count;
  for (Index i = 0; i < n; ++i) {
    const std::int64_t t = cache[static_cast<std::size_t>(i)].task_id;
    out[t] += static_cast<double>(alpha.row(i).mean());
    ++count[t];
  }
  for (auto& kv : out) kv.second /= static_cast<double>(count[kv.first]);
  return out;
}

template <class S>
double PolicyLearner<S>::gate_alpha(const std::uint8_t* images, const std::string& instruction) {
  AdapterSet<S>* ad = policy_->adapters();
  LVLA_CHECK(ad && ad->gate(), "Learner::gate_alpha: the method has no gate");
  Mat<S> c = policy_->gate_context(images, policy_->encode_text(instruction), eval_ws_).transpose();
  return static_cast<double>(ad->gate()->alpha(c).row(0).mean());
}

}  // namespace lvla
