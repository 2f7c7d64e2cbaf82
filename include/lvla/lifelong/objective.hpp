// The masked objective of LifelongVLA (paper eqs. 11-14). A mini-batch mixes current samples
// (the new task, mask m = 0) and replay samples (m = 1), each replay tuple re-noised with fresh
// diffusion variables (t', eps'):
//   L_new  = (1 / N_new) sum_{m_i = 0} || v_theta(x_t, t) - u ||^2              (eq. 11)
//   L_rep  = (1 / N_rep) sum_{m_i = 1} || v_theta(x_t', t') - u' ||^2           (eq. 12)
//   L_dist = (1 / N_rep) sum_{m_i = 1} || v_theta(x_t', t') - v_teacher(x_t', t') ||^2  (eq. 13)
//   L = L_new + lambda L_rep + beta L_dist                                      (eq. 14)
// Each term is normalised by its own sample count; here the squared norm is the mean over the
// chunk's H x A entries (mse_loss), the same for the three terms. The teacher is the detached
// policy after the previous task, evaluated on the same tuples with the same t', eps'. With the
// dual LoRA, eq. 4 routes the gradients: L_new reaches the short-term pathway only, lambda L_rep
// + beta L_dist the long-term one (the adapters restrict each pathway to its rows).
#pragma once

#include <vector>

#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief The per-sample weights of eqs. 11-12 for a batch with replay flags `replay` (one per
/// sample): w_new = 1 / N_new on current samples, w_rep = 1 / N_rep on replay samples, 0 else.
template <class S>
struct MaskedWeights {
  Vec<S> w_new, w_rep;  // (B)
  Index n_new = 0, n_rep = 0;
};

template <class S, class Sample>
MaskedWeights<S> masked_weights(const std::vector<Sample>& batch) {
  MaskedWeights<S> m;
  const Index b = static_cast<Index>(batch.size());
  for (const Sample& s : batch) (s.replay ? m.n_rep : m.n_new) += 1;
  m.w_new = Vec<S>::Zero(b);
  m.w_rep = Vec<S>::Zero(b);
  for (Index i = 0; i < b; ++i) {
    if (batch[static_cast<std::size_t>(i)].replay) m.w_rep[i] = S(1) / S(m.n_rep);
    else m.w_new[i] = S(1) / S(m.n_new);
  }
  return m;
}

}  // namespace lvla
