// Configuration of the action head's noise scheduler: which process (flow matching, DDPM, DDIM)
// and its parameters, validated in one place.
//
// The three kinds share one time convention: the network is conditioned on a time value
// t in (0, 1], t = 1 is pure noise and t -> 0 is data (openpi's pi0 convention; for DDPM/DDIM
// t = k / T for the discrete step k = 1..T). This header holds no numerics; see
// flow_matching.hpp, ddpm.hpp and scheduler.hpp.
#pragma once

#include <cmath>
#include <string>

#include "lvla/core/enum_names.hpp"
#include "lvla/core/error.hpp"

namespace lvla {

/// \brief Which noise process the action head is trained and sampled with.
enum class SchedulerKind {
  FlowMatching,  ///< rectified flow, openpi's pi0 convention; Euler sampler
  DDPM,          ///< DDPM, epsilon prediction, ancestral (posterior) sampler
  DDIM,          ///< same training as DDPM; DDIM sampler (eta = 0: deterministic)
};

/// \brief How the DDPM/DDIM betas beta_1..beta_T are laid out.
enum class BetaSchedule {
  Linear,  ///< beta_k linear from beta_start (k = 1) to beta_end (k = T) (Ho et al. 2020)
  Cosine,  ///< alpha_bar from the squared-cosine curve (Nichol & Dhariwal 2021)
};

/// \brief Everything that defines a scheduler. Fields a kind does not use are neither read nor
/// validated for that kind.
struct SchedulerConfig {
  SchedulerKind kind = SchedulerKind::FlowMatching;  ///< the process
  int inference_steps = 10;  ///< number of network evaluations when sampling (>= 1)

  // ---- flow matching: t = Beta(time_beta_a, time_beta_b) * (1 - time_min) + time_min ----
  double time_beta_a = 1.5;  ///< first Beta shape (openpi: 1.5)
  double time_beta_b = 1.0;  ///< second Beta shape (openpi: 1.0)
  double time_min = 0.001;   ///< lower end of the training time, in [0, 1) (openpi: 0.001)

  // ---- DDPM / DDIM ----
  int train_steps = 100;  ///< T, the number of discrete diffusion steps (>= 1)
  /// Default Cosine: it reaches pure noise at any T. The linear defaults below are Ho et al.'s
  /// values for T = 1000; for another T scale both by 1000 / T (Nichol & Dhariwal 2021), or
  /// alpha_bar_T stays far from 0 and sampling from N(0, I) starts off the forward marginal.
  BetaSchedule beta_schedule = BetaSchedule::Cosine;
  double beta_start = 1e-4;      ///< Linear: beta_1, in (0, 1)
  double beta_end = 0.02;        ///< Linear: beta_T, in [beta_start, 1)
  double cosine_offset = 0.008;  ///< Cosine: the offset s (> 0) of Nichol & Dhariwal
  double max_beta = 0.999;       ///< Cosine: betas are clipped to this, in (0, 1)
  double ddim_eta = 0.0;         ///< DDIM: eta in [0, 1]; 0 deterministic, 1 equals DDPM
  /// DDPM/DDIM: when > 0, the predicted clean sample is clamped to [-clip, clip] in every step
  /// (actions normalised to [-1, 1] typically use 1). 0 disables clamping.
  double clip_denoised = 0.0;
};

inline constexpr EnumName<SchedulerKind> kSchedulerKindNames[] = {
    {SchedulerKind::FlowMatching, "flow_matching"}, {SchedulerKind::FlowMatching, "flow"},
    {SchedulerKind::DDPM, "ddpm"}, {SchedulerKind::DDIM, "ddim"}};

/// \brief Lower-case name of a kind: "flow_matching", "ddpm", "ddim".
inline const char* scheduler_kind_name(SchedulerKind kind) {
  return enum_name(kSchedulerKindNames, kind, "scheduler kind");
}

/// \brief Parses "flow_matching" (or "flow"), "ddpm", "ddim"; throws lvla::Error otherwise.
/// \param name  the kind as written in a config file
inline SchedulerKind scheduler_kind_from_name(const std::string& name) {
  return enum_from_name(kSchedulerKindNames, name, "scheduler kind");
}

inline constexpr EnumName<BetaSchedule> kBetaScheduleNames[] = {{BetaSchedule::Linear, "linear"},
                                                                {BetaSchedule::Cosine, "cosine"}};

/// \brief Lower-case name of a beta schedule: "linear", "cosine".
inline const char* beta_schedule_name(BetaSchedule schedule) {
  return enum_name(kBetaScheduleNames, schedule, "beta schedule");
}

/// \brief Parses "linear" or "cosine"; throws lvla::Error otherwise.
/// \param name  the schedule as written in a config file
inline BetaSchedule beta_schedule_from_name(const std::string& name) {
  return enum_from_name(kBetaScheduleNames, name, "beta schedule");
}

/// \brief Throws lvla::Error naming the field, its valid range and its value when `config` is
/// not usable for its kind.
inline void scheduler_config_validate(const SchedulerConfig& config) {
  LVLA_CHECK(config.inference_steps >= 1, "SchedulerConfig.inference_steps: must be >= 1, got ",
             config.inference_steps);
  if (config.kind == SchedulerKind::FlowMatching) {
    LVLA_CHECK(config.time_beta_a > 0.0 && std::isfinite(config.time_beta_a),
               "SchedulerConfig.time_beta_a: must be finite and > 0, got ", config.time_beta_a);
    LVLA_CHECK(config.time_beta_b > 0.0 && std::isfinite(config.time_beta_b),
               "SchedulerConfig.time_beta_b: must be finite and > 0, got ", config.time_beta_b);
    LVLA_CHECK(config.time_min >= 0.0 && config.time_min < 1.0,
               "SchedulerConfig.time_min: must be in [0, 1), got ", config.time_min);
    return;
  }
  LVLA_CHECK(config.kind == SchedulerKind::DDPM || config.kind == SchedulerKind::DDIM,
             "SchedulerConfig.kind: unknown value ", static_cast<int>(config.kind));
  LVLA_CHECK(config.train_steps >= 1, "SchedulerConfig.train_steps: must be >= 1, got ",
             config.train_steps);
  LVLA_CHECK(config.inference_steps <= config.train_steps,
             "SchedulerConfig.inference_steps: must be <= train_steps (", config.train_steps,
             ") for ", scheduler_kind_name(config.kind), ", got ", config.inference_steps);
  if (config.beta_schedule == BetaSchedule::Linear) {
    LVLA_CHECK(config.beta_start > 0.0 && config.beta_start < 1.0,
               "SchedulerConfig.beta_start: must be in (0, 1), got ", config.beta_start);
    LVLA_CHECK(config.beta_end >= config.beta_start && config.beta_end < 1.0,
               "SchedulerConfig.beta_end: must be in [beta_start (", config.beta_start,
               "), 1), got ", config.beta_end);
  } else {
    LVLA_CHECK(config.beta_schedule == BetaSchedule::Cosine,
               "SchedulerConfig.beta_schedule: unknown value ",
               static_cast<int>(config.beta_schedule));
    LVLA_CHECK(config.cosine_offset > 0.0 && std::isfinite(config.cosine_offset),
               "SchedulerConfig.cosine_offset: must be finite and > 0, got ", config.cosine_offset);
    LVLA_CHECK(config.max_beta > 0.0 && config.max_beta < 1.0,
               "SchedulerConfig.max_beta: must be in (0, 1), got ", config.max_beta);
  }
  if (config.kind == SchedulerKind::DDIM)
    LVLA_CHECK(config.ddim_eta >= 0.0 && config.ddim_eta <= 1.0,
               "SchedulerConfig.ddim_eta: must be in [0, 1], got ", config.ddim_eta);
  LVLA_CHECK(config.clip_denoised >= 0.0 && !std::isnan(config.clip_denoised),
             "SchedulerConfig.clip_denoised: must be >= 0 (0 disables clamping), got ",
             config.clip_denoised);
}

}  // namespace lvla
