// What a training batch of PolicyLearner holds (member definitions): the current-task and raw
// samples, the augmented images (LearnerConfig::augment) and the tied alphas of the
// tied-gate ablation (MethodSpec::gate_tied_to_replay).
#pragma once

#include <cstdint>
#include <vector>

#include "lvla/lifelong/learner.hpp"

namespace lvla {

template <class S>
PolicySample<S> PolicyLearner<S>::current_policy_sample(const TaskData<S>& task, std::size_t idx) const {
  auto it = prefix_of_.find(&task);
  PolicySample<S> p;
  if (it == prefix_of_.end() || cfg_.augment.enabled()) {  // augmented images need a fresh prefix
    p = raw_policy_sample(task.samples[idx], false);
    p.context = gate_context_of(task, idx);
  } else {
    const LifelongSample<S>& s = task.samples[idx];
    const EncodedPrefix<S>& d = it->second[idx];
    p.h_pre = &d.h_pre;
    p.prefix_valid = &d.valid;
    p.context = &d.context;
    p.state = s.state;
    p.actions = s.actions;
  }
  p.aux = aux_target(task, idx);
  return p;
}

template <class S>
PolicySample<S> PolicyLearner<S>::raw_policy_sample(const LifelongSample<S>& s, bool replay) const {
  PolicySample<S> p;
  p.images = s.images.data();
  p.text = texts_.at(s.instruction);
  p.state = s.state;
  p.actions = s.actions;
  p.replay = replay;
  return p;
}

// Every sample of the batch with images gets a fresh augmented copy, drawn from the learner's RNG.
template <class S>
void PolicyLearner<S>::augment_batch() {
  const PolicyConfig& pc = policy_->config();
  const Index bytes = pc.cameras * pc.image_size * pc.image_size * 3;
  augmented_.resize(batch_.size());
  for (std::size_t i = 0; i < batch_.size(); ++i) {
    if (!batch_[i].images) continue;
    augmented_[i].resize(static_cast<std::size_t>(bytes));
    augment_images(batch_[i].images, augmented_[i].data(), pc.cameras, pc.image_size, cfg_.augment, rng_);
    batch_[i].images = augmented_[i].data();
  }
}

// The pathways in fixed roles: alpha 0 on current rows, 1 on replay rows; the teacher gives the
// task it learned last alpha 0. Cleared after the batch's backward.
template <class S>
void PolicyLearner<S>::tie_alphas_to_replay(const std::vector<PolicySample<S>>& batch) {
  const std::size_t b = batch.size();
  ws_.adapters.alpha_rows.resize(b);
  teacher_ws_.adapters.alpha_rows.resize(b);
  for (std::size_t i = 0; i < b; ++i) {
    const PolicySample<S>& s = batch[i];
    ws_.adapters.alpha_rows[i] = s.replay ? 1.0 : 0.0;
    teacher_ws_.adapters.alpha_rows[i] = s.replay && s.task != last_task_id_ ? 1.0 : 0.0;
  }
}

}  // namespace lvla
