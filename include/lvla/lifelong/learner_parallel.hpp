// PolicyLearner's gradients in slices (member definitions): one slice of a step's batch
// (micro-batches, LearnerConfig::micro_batches; data-parallel processes, set_communicator;
// lvla/distributed/data_parallel.hpp).
#pragma once

#include <memory>
#include <vector>

#include "lvla/lifelong/learner.hpp"

namespace lvla {

template <class S>
void PolicyLearner<S>::set_communicator(std::shared_ptr<Communicator> comm) {
  const int n = comm ? comm->size() : 1;
  LVLA_CHECK(n == 1 || cfg_.micro_batches == 1 || cfg_.micro_batches == n, "Learner::set_communicator: ", n,
             " processes compute one slice of the batch each, but LearnerConfig::micro_batches is ",
             cfg_.micro_batches, "; set it to 1 or ", n);
  LVLA_CHECK(n <= cfg_.batch_current, "Learner::set_communicator: ", n, " processes need at least one sample each, "
             "but batch_current is ", cfg_.batch_current, "; use fewer processes or a larger batch");
  LVLA_CHECK(n == 1 || !method_.info_nce, "Learner::set_communicator: ", method_.name, "'s InfoNCE anchor contrasts "
             "the rows of the whole batch, which data-parallel slices do not see; train it in one process");
  comm_ = std::move(comm);
}

template <class S>
void PolicyLearner<S>::teacher_forward(const std::vector<PolicySample<S>>& batch, const std::vector<double>& times,
                                       const Mat<S>& eps, const Vec<S>& w) {
  const Index b = static_cast<Index>(batch.size()), h = policy_->config().horizon, a = policy_->config().action_dim;
  std::vector<Index> rows;
  for (Index i = 0; i < b; ++i)
    if (w[i] != S(0)) rows.push_back(i);
  if (method_.info_nce || static_cast<Index>(rows.size()) == b) {  // InfoNCE reads every row's features
    teacher_->forward(batch, times, eps, v_teacher_, teacher_target_, teacher_ws_);
    return;
  }
  // rows weighed 0 get 0: their terms are 0 times a finite difference either way
  v_teacher_.setZero(b * h, a);
  if (rows.empty()) return;
  const Index n = static_cast<Index>(rows.size());
  teacher_batch_.clear();
  teacher_times_.clear();
  teacher_eps_.resize(n * h, a);
  std::vector<double> tied;  // the tied alphas of these rows (MethodSpec::gate_tied_to_replay)
  for (Index r = 0; r < n; ++r) {
    const std::size_t i = static_cast<std::size_t>(rows[static_cast<std::size_t>(r)]);
    teacher_batch_.push_back(batch[i]);
    teacher_times_.push_back(times[i]);
    teacher_eps_.middleRows(r * h, h) = eps.middleRows(static_cast<Index>(i) * h, h);
    if (!teacher_ws_.adapters.alpha_rows.empty()) tied.push_back(teacher_ws_.adapters.alpha_rows[i]);
  }
  if (!teacher_ws_.adapters.alpha_rows.empty()) teacher_ws_.adapters.alpha_rows = tied;
  teacher_->forward(teacher_batch_, teacher_times_, teacher_eps_, teacher_v_rows_, teacher_target_, teacher_ws_);
  for (Index r = 0; r < n; ++r)
    v_teacher_.middleRows(rows[static_cast<std::size_t>(r)] * h, h) = teacher_v_rows_.middleRows(r * h, h);
}

template <class S>
std::vector<double> PolicyLearner<S>::slice_gradients(BatchSlice sl, const MaskedWeights<S>& mw, const Terms& terms) {
  const PolicyConfig& pc = policy_->config();
  const Index h = pc.horizon;
  const Index b_all = static_cast<Index>(batch_.size());
  const bool whole = sl.begin == 0 && sl.end == b_all;
  if (!whole) {
    slice_batch_.assign(batch_.begin() + sl.begin, batch_.begin() + sl.end);
    slice_times_.assign(times_.begin() + sl.begin, times_.begin() + sl.end);
    slice_eps_ = eps_.middleRows(sl.begin * h, sl.size() * h);
  }
  const std::vector<PolicySample<S>>& batch = whole ? batch_ : slice_batch_;
  const std::vector<double>& times = whole ? times_ : slice_times_;
  const Mat<S>& eps = whole ? eps_ : slice_eps_;
  const Vec<S> w_new = whole ? mw.w_new : Vec<S>(mw.w_new.segment(sl.begin, sl.size()));
  const Vec<S> w_rep = whole ? mw.w_rep : Vec<S>(mw.w_rep.segment(sl.begin, sl.size()));
  const Index n_rep = mw.n_rep;  // the whole batch's: every slice takes the same branches
  if (method_.gate_tied_to_replay) tie_alphas_to_replay(batch);
  policy_->forward(batch, times, eps, v_, target_, ws_);
  // {5 losses, then each row's mean gate alpha over the layers (dual LoRA; 0 outside the slice)}
  AdapterSet<S>* ad = policy_->adapters();
  const bool gated = ad && ad->gate();
  std::vector<double> out(5 + (gated ? static_cast<std::size_t>(b_all) : 0), 0.0);
  if (gated) {
    const Mat<S>& alpha = ws_.adapters.gate.out.values;
    for (Index i = 0; i < alpha.rows() && i < sl.size(); ++i)
      out[5 + static_cast<std::size_t>(sl.begin + i)] = static_cast<double>(alpha.row(i).mean());
  }
  // eqs. 11-14: separately normalised new / replay terms
  double l_new = 0, l_rep = 0, l_dist = 0, l_nce = 0, l_aux = 0;
  Mat<S> dv_term;
  l_new = static_cast<double>(mse_loss<S>(v_, target_, w_new, nullptr, &dv_));
  if (!terms.new_task) dv_.setZero();
  const S keep = terms.retention ? S(1) : S(0);
  if (n_rep > 0) {
    l_rep = static_cast<double>(mse_loss<S>(v_, target_, w_rep, nullptr, &dv_term));
    dv_ += keep * S(cfg_.lambda) * dv_term;
  }
  Mat<S> d_pooled;
  const bool have_teacher = teacher_ && tasks_done_ > 0;
  if (have_teacher && method_.distill != DistillKind::None) {
    const bool on_replay = method_.distill == DistillKind::OnReplay;
    if (!on_replay || n_rep > 0) {
      const Vec<S>& w = on_replay ? w_rep : w_new;
      teacher_forward(batch, times, eps, w);
      l_dist = static_cast<double>(mse_loss<S>(v_, v_teacher_, w, nullptr, &dv_term));
      // LwF's distillation is on current samples: it belongs to the new-task side there
      dv_ += (on_replay ? keep : (terms.new_task ? S(1) : S(0))) * S(cfg_.beta) * dv_term;
    }
  }
  if (have_teacher && method_.info_nce && n_rep > 1) {
    // (set_communicator and micro_batches > 1 refuse InfoNCE: here the slice is the batch)
    LVLA_CHECK(whole, "Learner: ", method_.name, "'s InfoNCE anchor needs the whole batch; set "
               "LearnerConfig::micro_batches to 1");
    if (method_.distill == DistillKind::None)
      teacher_->forward(batch, times, eps, v_teacher_, teacher_target_, teacher_ws_);
    l_nce = info_nce(d_pooled);
    if (!terms.retention) d_pooled.setZero();
  }
  if (aux_) l_aux = aux_loss(batch, w_new, terms.new_task ? static_cast<S>(cfg_.aux_weight) : S(0), d_pooled);
  policy_->backward(dv_, ws_, d_pooled.size() ? &d_pooled : nullptr);
  // the tied alphas belong to this batch only (the workspaces encode single samples too)
  ws_.adapters.alpha_rows.clear();
  teacher_ws_.adapters.alpha_rows.clear();
  out[0] = l_new;
  out[1] = l_rep;
  out[2] = l_dist;
  out[3] = l_nce;
  out[4] = l_aux;
  return out;
}

}  // namespace lvla
