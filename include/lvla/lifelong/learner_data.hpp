// What PolicyLearner derives from a task's data (member definitions): the checks of its
// samples and auxiliary targets, the normalisers and the gate's context standardisation fitted
// on the first task, and the encodings computed once per task (instructions, frozen prefixes,
// gate contexts).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "lvla/lifelong/learner.hpp"

namespace lvla {

template <class S>
void PolicyLearner<S>::encode_task(const TaskData<S>& data) {
  for (const LifelongSample<S>& s : data.samples)
    if (!texts_.count(s.instruction)) texts_[s.instruction] = policy_->encode_text(s.instruction);
  if (contexts_cached() && !context_of_.count(&data)) {
    std::vector<Vec<S>>& ctx = context_of_[&data];
    ctx.reserve(data.samples.size());
    for (const LifelongSample<S>& s : data.samples)
      ctx.push_back(policy_->gate_context(s.images.data(), texts_.at(s.instruction), ws_));
  }
  if (!prefix_is_frozen() || prefix_of_.count(&data)) return;
  std::vector<EncodedPrefix<S>>& enc = prefix_of_[&data];
  enc.resize(data.samples.size());
  for (std::size_t i = 0; i < data.samples.size(); ++i) {
    const LifelongSample<S>& s = data.samples[i];
    policy_->make_prefix_cache(s.images.data(), texts_.at(s.instruction), enc[i].h_pre, enc[i].valid,
                               enc[i].context, ws_);
  }
}

template <class S>
void PolicyLearner<S>::fit_normalizers(const TaskData<S>& data) {
  // statistics of the first task's data (a deployment knows its robot's ranges up front; the
  // later tasks reuse them so that cached actions keep their meaning)
  const PolicyConfig& pc = policy_->config();
  const Index n = static_cast<Index>(data.samples.size());
  Mat<S> st(n, pc.state_dim), ac(n * pc.horizon, pc.action_dim);
  for (Index i = 0; i < n; ++i) {
    st.row(i) = data.samples[static_cast<std::size_t>(i)].state.transpose();
    ac.middleRows(i * pc.horizon, pc.horizon) = data.samples[static_cast<std::size_t>(i)].actions;
  }
  if (policy_->action_normalizer().kind() == NormalizationKind::None &&
      policy_->state_normalizer().kind() == NormalizationKind::None &&
      pc.action_normalization != NormalizationKind::None) {
    policy_->fit_normalizers(st, ac);
  }
  if (teacher_) {
    teacher_->state_normalizer() = policy_->state_normalizer();
    teacher_->action_normalizer() = policy_->action_normalizer();
  }
  normalizers_fitted_ = true;
}

template <class S>
void PolicyLearner<S>::fit_gate_context(const TaskData<S>& data) {
  const Index n = static_cast<Index>(data.samples.size());
  Mat<S> c(n, policy_->gate()->config().context_dim);
  const auto it = prefix_of_.find(&data);
  for (Index i = 0; i < n; ++i) {
    if (it != prefix_of_.end()) {
      c.row(i) = it->second[static_cast<std::size_t>(i)].context.transpose();
    } else if (const Vec<S>* given = gate_context_of(data, static_cast<std::size_t>(i))) {
      c.row(i) = given->transpose();
    } else {
      const LifelongSample<S>& s = data.samples[static_cast<std::size_t>(i)];
      c.row(i) = policy_->gate_context(s.images.data(), texts_.at(s.instruction), ws_).transpose();
    }
  }
  policy_->gate()->fit_context_normalization(c);
  if (teacher_ && teacher_->gate())
    teacher_->gate()->set_context_normalization(policy_->gate()->context_center(), policy_->gate()->context_spread());
}

template <class S>
void PolicyLearner<S>::check_aux_targets(const TaskData<S>& data) {
  if (cfg_.aux_weight <= 0 || aux_of_.count(&data)) return;
  const Index p = aux_ ? aux_->targets() : static_cast<Index>(data.samples.front().aux.size());
  LVLA_CHECK(p > 0, "Learner: aux_weight = ", cfg_.aux_weight, " needs an auxiliary target in every sample "
             "(LifelongSample::aux), and the samples of '", data.name, "' have none; set aux_weight to 0 or fill the targets");
  Vec<S> mean = Vec<S>::Zero(p), sq = Vec<S>::Zero(p);
  for (const LifelongSample<S>& s : data.samples) {
    LVLA_CHECK(s.aux.size() == p, "Learner: a sample of '", data.name, "' has an auxiliary target of ", s.aux.size(),
               " entries, expected ", p, " (every sample of every task must have the same)");
    LVLA_CHECK(s.aux.allFinite(), "Learner: a sample of '", data.name, "' has a non-finite auxiliary target");
    mean += s.aux;
  }
  const S n = static_cast<S>(data.samples.size());
  mean /= n;
  for (const LifelongSample<S>& s : data.samples) sq += (s.aux - mean).array().square().matrix();
  Vec<S> scale = (sq / n).array().sqrt().matrix();
  for (Index j = 0; j < p; ++j)
    if (!(scale[j] > S(1e-6))) scale[j] = S(1);
  std::vector<Vec<S>>& out = aux_of_[&data];
  out.reserve(data.samples.size());
  for (const LifelongSample<S>& s : data.samples) out.push_back(((s.aux - mean).array() / scale.array()).matrix());
  if (!aux_) aux_ = std::make_unique<AuxHead<S>>(p, policy_->config().width, cfg_.lr_lora);
}

template <class S>
void PolicyLearner<S>::check_task_data(const TaskData<S>& data, const char* who) const {
  LVLA_CHECK(!data.samples.empty(), who, ": task '", data.name, "' has no samples");
  const PolicyConfig& pc = policy_->config();
  for (const LifelongSample<S>& s : data.samples) {
    LVLA_CHECK(static_cast<Index>(s.images.size()) == pc.cameras * pc.image_size * pc.image_size * 3, who,
               ": a sample of '", data.name, "' has ", s.images.size(), " image bytes, the policy expects ",
               pc.cameras * pc.image_size * pc.image_size * 3);
    LVLA_CHECK(s.state.size() == pc.state_dim && s.actions.rows() == pc.horizon && s.actions.cols() == pc.action_dim,
               who, ": a sample of '", data.name, "' has state ", s.state.size(), " and actions (", s.actions.rows(),
               ", ", s.actions.cols(), "), the policy expects ", pc.state_dim, " and (", pc.horizon, ", ",
               pc.action_dim, ")");
    LVLA_CHECK(s.state.allFinite() && s.actions.allFinite(), who, ": a sample of '", data.name,
               "' has a non-finite ", s.state.allFinite() ? "action" : "state",
               " value; every task's states and actions must be finite");
  }
}

}  // namespace lvla
