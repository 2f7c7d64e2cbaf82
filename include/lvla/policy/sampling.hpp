// Batched sampling of VlaPolicy: act_batch and the single denoising step (member definitions;
// included by vla_policy.hpp, the declarations and their documentation are there).
#pragma once

#include <vector>

#include "lvla/policy/vla_policy.hpp"

namespace lvla {

template <class S>
std::vector<Mat<S>> VlaPolicy<S>::act_batch(const std::vector<PolicySample<S>>& obs, const std::vector<Rng*>& rngs,
                                           PolicyWorkspace<S>& ws) const {
  begin_sampling(obs, ws);
  check_generators("VlaPolicy::act_batch", rngs, ws.batch);
  const Index b = ws.batch, h = cfg_.horizon, a = cfg_.action_dim;
  Mat<S> x(b * h, a);
  initial_noise(x, rngs);
  for (int k = 0; k < inference_steps(); ++k) denoise_step(x, k, rngs, ws);
  std::vector<Mat<S>> out(static_cast<std::size_t>(b));
  for (Index i = 0; i < b; ++i) {
    Mat<S>& chunk = out[static_cast<std::size_t>(i)];
    chunk = x.middleRows(i * h, h);
    action_norm_.unnormalize(chunk);
  }
  return out;
}

template <class S>
void VlaPolicy<S>::begin_sampling(const std::vector<PolicySample<S>>& obs, PolicyWorkspace<S>& ws) const {
  const Index b = static_cast<Index>(obs.size());
  LVLA_CHECK(b > 0, "VlaPolicy::begin_sampling: no observations");
  for (Index i = 0; i < b; ++i) {
    const PolicySample<S>& o = obs[static_cast<std::size_t>(i)];
    LVLA_CHECK(o.state.size() == cfg_.state_dim, "VlaPolicy::begin_sampling: observation ", i, " state has ",
               o.state.size(), " features, expected ", cfg_.state_dim);
    LVLA_CHECK(o.state.allFinite(), "VlaPolicy::begin_sampling: observation ", i,
               " has a non-finite state value (the chunk would be NaN)");
    LVLA_CHECK(!o.replay, "VlaPolicy::begin_sampling: observation ", i, " is marked as replay (a training flag)");
  }
  prepare_prefix(obs, ws);
  if (merged_sampling_ && adapters_) {
    // the gate ran in prepare_prefix; the prefix's own adapters (adapt_prefix) are done by now
    adapters_->merge_weights(ws.actx_dec, {"decoder.", "suffix."}, ws.merged, ws.gemm);
    ws.actx_dec.merged = &ws.merged;
  }
  ensure_shape(ws.state_n, b, cfg_.state_dim);
  for (Index i = 0; i < b; ++i) ws.state_n.row(i) = obs[static_cast<std::size_t>(i)].state.transpose();
  state_norm_.normalize(ws.state_n);
  ws.state_tok.resize(0, cfg_.width);  // the first decode computes the state tokens
  ws.sampling = b;
}

template <class S>
void VlaPolicy<S>::initial_noise(Mat<S>& x, const std::vector<Rng*>& rngs) const {
  const Index h = cfg_.horizon, b = static_cast<Index>(rngs.size());
  check_generators("VlaPolicy::initial_noise", rngs, b);
  check_shape("VlaPolicy::initial_noise: x", x.rows(), x.cols(), b * h, cfg_.action_dim);
  Mat<S> block(h, cfg_.action_dim);
  for (Index i = 0; i < b; ++i) {
    rngs[static_cast<std::size_t>(i)]->fill_normal(block);
    if (temperature_ != 1.0) block *= static_cast<S>(temperature_);
    x.middleRows(i * h, h) = block;
  }
}

template <class S>
void VlaPolicy<S>::denoise_velocity(const Mat<S>& x, double t, Mat<S>& v, PolicyWorkspace<S>& ws) const {
  LVLA_CHECK(ws.sampling > 0 && ws.sampling == ws.batch, "VlaPolicy::denoise_velocity: call begin_sampling on this "
             "workspace first (a forward on it since replaced the prepared sampling)");
  const Index b = ws.batch;
  check_shape("VlaPolicy::denoise_velocity: x", x.rows(), x.cols(), b * cfg_.horizon, cfg_.action_dim);
  LVLA_CHECK(std::isfinite(t), "VlaPolicy::denoise_velocity: t must be finite, got ", t);
  ws.x_t = x;
  ensure_size(ws.times, b);
  ws.times.setConstant(static_cast<S>(t));
  decode(ws, false);
  v = ws.v;
}

template <class S>
void VlaPolicy<S>::denoise_step(Mat<S>& x, int k, const std::vector<Rng*>& rngs, PolicyWorkspace<S>& ws) const {
  LVLA_CHECK(k >= 0 && k < inference_steps(), "VlaPolicy::denoise_step: step ", k, " is not in [0, ",
             inference_steps(), ")");
  const std::vector<double>& ts = scheduler_.timesteps();
  denoise_velocity(x, ts[static_cast<std::size_t>(k)], ws.step_v, ws);
  check_generators("VlaPolicy::denoise_step", rngs, ws.batch);
  const Index h = cfg_.horizon;
  // sample by sample, so that each chunk's update is the lone chunk's, whatever B
  for (Index i = 0; i < ws.batch; ++i) {
    ws.step_x = x.middleRows(i * h, h);
    scheduler_.step(ws.step_x, ws.step_v.middleRows(i * h, h), ts[static_cast<std::size_t>(k)],
                    ts[static_cast<std::size_t>(k) + 1], *rngs[static_cast<std::size_t>(i)]);
    x.middleRows(i * h, h) = ws.step_x;
  }
}

}  // namespace lvla
