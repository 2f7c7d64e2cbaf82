// What the policy reads and keeps per call: an encoded instruction (TextTokens), one training
// sample (PolicySample: raw observations or a cached prefix), and the per-thread workspace of
// every forward and backward pass (PolicyWorkspace; the model itself is only read).
#pragma once

#include <cstdint>
#include <vector>

#include "lvla/core/gemm.hpp"
#include "lvla/core/tensor.hpp"
#include "lvla/lora/adapted_linear.hpp"
#include "lvla/nn/nn.hpp"

namespace lvla {

/// \brief Encoded instruction: ids and validity of max_text_tokens positions.
struct TextTokens {
  std::vector<int> ids;
  std::vector<unsigned char> valid;
};

/// \brief One training sample: either raw observations (a current sample) or a cached prefix
/// (a replay sample of the prefix cache). States and actions are raw (unnormalised).
template <class S>
struct PolicySample {
  const std::uint8_t* images = nullptr;  ///< cameras * S * S * 3 bytes (HWC per camera) or null
  TextTokens text;                       ///< with images
  const Mat<S>* h_pre = nullptr;         ///< (T_pre, C) cached prefix tokens, or null
  const std::vector<unsigned char>* prefix_valid = nullptr;  ///< (T_pre) with h_pre
  /// (C) the frozen gate context (VlaPolicy::gate_context): required with h_pre; optional with
  /// images, where it spares the frozen prefix pass that would only compute it (adapters on the
  /// prefix of a frozen backbone)
  const Vec<S>* context = nullptr;
  Vec<S> state;                          ///< (Ds) raw
  Mat<S> actions;                        ///< (H, A) raw action chunk
  bool replay = false;                   ///< routes gradients (eq. 4); never an input
  std::int64_t task = -1;                ///< a replay sample's task id (bookkeeping; -1: unknown); never an input
  const Vec<S>* aux = nullptr;           ///< the learner's auxiliary target (LearnerConfig::aux_weight); never an input
};

/// \brief Everything one forward/backward needs besides the model (per thread).
template <class S>
struct PolicyWorkspace {
  GemmWorkspace<S> gemm;
  Index batch = 0, raw = 0;               // samples in the batch; of them with raw observations
  std::vector<Index> raw_index;           // batch index of each raw sample
  // prefix (raw samples)
  Mat<S> patches, img_tok, text_tok, x_pre, h_raw, h_frozen, dx_pre, dh_raw;
  std::vector<int> ids;
  Mask raw_valid;                          // (raw, T_pre)
  LinearCache<S> c_patch;
  TransformerCache<S> prefix_cache, frozen_cache;
  // decoder input
  Mat<S> h_pre;                            // (B*T_pre, C)
  Mask key_valid;                          // (B, T_pre + 1 + H)
  Mask dec_mask;                           // (1 + H, T_pre + 1 + H)
  Mat<S> context;                          // (B, C)
  std::vector<unsigned char> replay;       // (B)
  // suffix
  Mat<S> state_n, state_tok, x_t, act_tok, temb, cat, act_emb, suffix, dec_out, act_rows, v;
  Vec<S> times;                            // (B)
  LinearCache<S> c_state, c_ain, c_aout;
  MlpCache<S> c_mlp;
  TransformerMemory<S> mem;
  TransformerCache<S> dec_cache;
  // backward scratch
  Mat<S> d_act_rows, d_dec_out, d_suffix, d_act_emb, d_cat, d_h_pre, d_state_tok;
  AdapterContext<S> actx_prefix, actx_dec;
  AdapterSetCache<S> adapters;             // the gate's (router's) values of this batch
  bool prefix_rows_all = false;            // the prefix pass ran on all B rows (adapted prefix)
  // batched sampling (VlaPolicy::begin_sampling)
  Index sampling = 0;                      // observations begin_sampling prepared; 0: none (a forward replaced it)
  Mat<S> step_v, step_x;                   // (B*H, A) prediction of a denoising step; (H, A) one sample's block
  MergedWeights<S> merged;                 // the decoder's merged adapters (VlaPolicy::set_merged_sampling)
};

}  // namespace lvla
