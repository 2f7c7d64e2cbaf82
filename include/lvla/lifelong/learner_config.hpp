// The hyper-parameters every lifelong method shares (LearnerConfig, paper defaults where the
// paper gives them) and the losses a training step reports (StepLosses).
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <utility>
#include <vector>

#include "lvla/core/error.hpp"
#include "lvla/policy/augment.hpp"
#include "lvla/replay/prefix_cache.hpp"

namespace lvla {

/// \brief Hyper-parameters shared by every method (paper defaults where the paper gives them).
struct LearnerConfig {
  int batch_current = 16;      ///< current-task samples per step
  int batch_replay = 16;       ///< replay samples per step (once the buffer holds any)
  std::size_t memory = 500;    ///< M, reservoir capacity
  std::size_t quota = 50;      ///< c_t, samples cached per task
  double lambda = 1.0;         ///< weight of L_rep
  double beta = 0.1;           ///< weight of L_dist (LifelongVLA) / of LwF's distillation
  double info_nce_weight = 0.1;
  double info_nce_temperature = 0.1;
  double ewc_lambda = 1000.0;  ///< EWC penalty strength
  double ewc_gamma = 0.9;      ///< online EWC decay of the old Fisher
  int ewc_batches = 8;         ///< batches that estimate the Fisher at the end of a task
  double lr_backbone = 1e-4;   ///< SFT
  double lr_lora = 1e-3;       ///< single LoRA / experts
  double lr_short = 1e-3;      ///< eta_sh
  double lr_long = 3e-4;       ///< eta_lg (< eta_sh)
  double lr_gate = 1e-2;       ///< the gate starts at alpha = 0.5 and needs a faster rate to move
  double grad_clip = 1.0;
  /// Weight of an auxiliary regression in the objective (0: off). A linear head on the decoder's
  /// pooled action features (VlaPolicy::pooled_action_features) predicts every current sample's
  /// LifelongSample::aux target (the pipeline's: where the objects are), standardised per task
  /// and entry with that task's own mean and spread; aux_weight times its mean squared error
  /// joins L_new, and its gradient runs through the decoder into the trained weights, so that
  /// they must carry what the target names from the observation. The head trains with them
  /// (AdamW at lr_lora under the same schedule and clipping) and is never used at inference;
  /// replay samples carry no target.
  double aux_weight = 0.0;
  int warmup_steps = 20;
  /// Per-task learning-rate decay (0: off, the rate stays constant after the warm-up). With
  /// lr_decay_steps = T > warmup_steps every task's rate follows LrSchedule::cosine(warmup_steps, T,
  /// lr_floor) over its own steps: linear warm-up, cosine decay to lr_floor times the rate at
  /// step T, lr_floor after. Set T to the steps each task trains for.
  int lr_decay_steps = 0;
  double lr_floor = 0.1;  ///< the decay's final factor, in [0, 1]
  /// Exponential moving average of the trained weights within a task (0: off). After every
  /// step avg = d avg + (1 - d) theta, starting from the weights at begin_task; end_task puts the
  /// average in place of the trained weights, so evaluation, the teacher, the replay cache, EWC's
  /// anchor and the next task all start from it (the optimizer's moments are kept). Typical 0.99.
  double ema_decay = 0;
  /// Warm the average's decay up: the n-th update of a task (from 1) uses min(ema_decay,
  /// (1 + n) / (10 + n)), so the weights at begin_task are forgotten within tens of steps instead
  /// of weighing ema_decay^n (5 % after 300 steps at 0.99). Off by default.
  bool ema_warmup = false;
  CachePrecision cache_precision = CachePrecision::F32;
  /// Augmentation of the camera images of every training sample that has them (off by default):
  /// current samples are then encoded from their augmented images at every step instead of from
  /// the precomputed prefix, and raw replay samples are augmented afresh each time they are drawn;
  /// the prefix cache keeps the un-augmented prefix (latent replay cannot re-augment). The draws
  /// come from the learner's seeded generator. Validated against the policy's image size.
  ImageAugmentation augment;
  /// Slices of each step's batch whose gradients are computed one after another and summed
  /// (gradient accumulation; 1: one backward over the whole batch). The gradient is the same up
  /// to rounding; k slices give exactly what k data-parallel processes give
  /// (PolicyLearner::set_communicator, lvla/distributed/data_parallel.hpp). At most
  /// batch_current; methods whose loss couples the batch's rows (InfoNCE) need 1.
  int micro_batches = 1;
  std::uint64_t seed = 0;

  void validate() const {
    LVLA_CHECK(batch_current > 0, "LearnerConfig: batch_current must be > 0, got ", batch_current);
    LVLA_CHECK(batch_replay > 0, "LearnerConfig: batch_replay must be > 0, got ", batch_replay);
    LVLA_CHECK(micro_batches >= 1 && micro_batches <= batch_current, "LearnerConfig: micro_batches must be in [1, ",
               "batch_current = ", batch_current, "] (every slice of the batch needs a sample), got ", micro_batches);
    LVLA_CHECK(memory > 0, "LearnerConfig: memory (M) must be > 0, got 0");
    LVLA_CHECK(quota > 0, "LearnerConfig: quota (c_t) must be > 0, got 0");
    for (auto kv : std::vector<std::pair<const char*, double>>{{"lambda", lambda}, {"beta", beta},
                                                               {"info_nce_weight", info_nce_weight},
                                                               {"ewc_lambda", ewc_lambda}})
      LVLA_CHECK(kv.second >= 0 && std::isfinite(kv.second), "LearnerConfig: ", kv.first,
                 " must be finite and >= 0, got ", kv.second);
    for (auto kv : std::vector<std::pair<const char*, double>>{{"lr_backbone", lr_backbone}, {"lr_lora", lr_lora},
                                                               {"lr_short", lr_short}, {"lr_long", lr_long},
                                                               {"lr_gate", lr_gate}})
      LVLA_CHECK(kv.second > 0 && std::isfinite(kv.second), "LearnerConfig: ", kv.first,
                 " must be finite and > 0, got ", kv.second);
    LVLA_CHECK(lr_long < lr_short, "LearnerConfig: eta_lg (lr_long = ", lr_long,
               ") must be below eta_sh (lr_short = ", lr_short, ")");
    LVLA_CHECK(ewc_gamma >= 0 && ewc_gamma <= 1, "LearnerConfig: ewc_gamma must be in [0, 1], got ", ewc_gamma);
    LVLA_CHECK(info_nce_temperature > 0, "LearnerConfig: info_nce_temperature must be > 0");
    LVLA_CHECK(grad_clip > 0 && std::isfinite(grad_clip), "LearnerConfig: grad_clip must be finite and > 0, got ", grad_clip);
    LVLA_CHECK(aux_weight >= 0 && std::isfinite(aux_weight), "LearnerConfig: aux_weight must be >= 0, got ",
               aux_weight);
    LVLA_CHECK(warmup_steps >= 0 && ewc_batches > 0, "LearnerConfig: warmup_steps >= 0 and ewc_batches > 0");
    LVLA_CHECK(lr_decay_steps >= 0, "LearnerConfig: lr_decay_steps must be >= 0, got ", lr_decay_steps);
    LVLA_CHECK(lr_decay_steps == 0 || lr_decay_steps > warmup_steps, "LearnerConfig: lr_decay_steps (",
               lr_decay_steps, ") must be 0 (no decay) or more than warmup_steps (", warmup_steps,
               "); set it to the steps each task trains for");
    LVLA_CHECK(lr_floor >= 0 && lr_floor <= 1, "LearnerConfig: lr_floor must be in [0, 1], got ", lr_floor);
    LVLA_CHECK(ema_decay >= 0 && ema_decay < 1, "LearnerConfig: ema_decay must be in [0, 1) (0 turns the weight ",
               "average off; 0.99 averages over about 100 steps), got ", ema_decay);
    LVLA_CHECK(!ema_warmup || ema_decay > 0, "LearnerConfig: ema_warmup warms up the weight average's decay, which is "
               "off (ema_decay = 0); set ema_decay (e.g. 0.99) or leave ema_warmup false");
  }
};

/// \brief Losses of one training step (each already normalised by its sample count).
struct StepLosses {
  double total = 0, new_task = 0, replay = 0, distill = 0, nce = 0, ewc = 0;
  double aux = 0;  ///< the auxiliary regression's mean squared error (LearnerConfig::aux_weight)
};

}  // namespace lvla
