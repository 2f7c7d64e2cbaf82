// DDPM / DDIM numerics for the action head, as free functions over a precomputed schedule.
//
// Discrete steps k = 1..T with betas beta_k (linear, Ho et al. 2020 sec. 4; or cosine,
// Nichol & Dhariwal 2021 eq. 17), alpha_bar_k = prod_{i<=k} (1 - beta_i), alpha_bar_0 = 1.
// Forward noising x_k = sqrt(alpha_bar_k) y + sqrt(1 - alpha_bar_k) eps (Ho eq. 4), epsilon
// prediction, the ancestral step from the posterior q(x_{k'} | x_k, y_hat) (Ho eqs. 6-7, taken
// between any k' < k so that fewer inference steps skip along the grid) and the DDIM step (Song
// et al. 2021 eq. 12). The network sees the time value t = k / T. Nothing here draws the initial
// noise, owns buffers or calls the network; see scheduler.hpp.
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "lvla/core/error.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/core/tensor.hpp"
#include "lvla/diffusion/detail.hpp"
#include "lvla/diffusion/scheduler_config.hpp"

namespace lvla {

/// \brief The tables of a DDPM schedule, indexed by the step k = 0..T (k = 0 is the data).
struct DdpmSchedule {
  int train_steps = 0;             ///< T
  std::vector<double> betas;       ///< (T + 1); betas[0] = 0, betas[k] = beta_k
  std::vector<double> alpha_bars;  ///< (T + 1); alpha_bars[0] = 1, alpha_bars[k] = alpha_bar_k
};

namespace detail {

/// Fills alpha_bars as the running product of (1 - beta_k).
inline void ddpm_fill_alpha_bars(DdpmSchedule& schedule) {
  const std::size_t n = schedule.betas.size();
  schedule.alpha_bars.assign(n, 1.0);
  for (std::size_t k = 1; k < n; ++k)
    schedule.alpha_bars[k] = schedule.alpha_bars[k - 1] * (1.0 - schedule.betas[k]);
  // the sampler divides by sqrt(alpha_bar_k): a product that underflows (to a subnormal or 0)
  // would give inf/NaN or wildly amplified chunks
  LVLA_CHECK(schedule.alpha_bars.back() >= std::numeric_limits<double>::min(), "DDPM schedule: alpha_bar_T = "
             "prod(1 - beta_k) underflows over ", n - 1, " steps (", schedule.alpha_bars.back(),
             "); lower beta_end or train_steps");
}

/// The squared-cosine curve f(u) = cos^2((u + s) / (1 + s) * pi / 2) of Nichol & Dhariwal.
inline double cosine_curve(double u, double offset) {
  const double c = std::cos((u + offset) / (1.0 + offset) * 1.57079632679489661923);
  return c * c;
}

/// Throws unless 0 <= k_prev < k <= T.
inline void ddpm_check_step_pair(const char* what, const DdpmSchedule& schedule, int k,
                                 int k_prev) {
  LVLA_CHECK(schedule.train_steps >= 1 &&
                 schedule.alpha_bars.size() == static_cast<std::size_t>(schedule.train_steps) + 1,
             what, ": schedule is empty or inconsistent (build it with ddpm_make_schedule)");
  LVLA_CHECK(k >= 1 && k <= schedule.train_steps, what, ": step k must be in [1, ",
             schedule.train_steps, "], got ", k);
  LVLA_CHECK(k_prev >= 0 && k_prev < k, what, ": previous step k_prev must be in [0, ", k - 1,
             "], got ", k_prev);
}

/// Coefficient-wise clamp of the predicted clean sample; clip <= 0 disables it.
inline double clip_value(double v, double clip) {
  return clip > 0.0 ? std::min(std::max(v, -clip), clip) : v;
}

}  // namespace detail

/// \brief Linear schedule: beta_k = beta_start + (k - 1) / (T - 1) * (beta_end - beta_start)
/// (beta_1 = beta_start when T = 1), as in Ho et al. 2020.
/// \param train_steps  T >= 1
/// \param beta_start   beta_1, in (0, 1)
/// \param beta_end     beta_T, in [beta_start, 1)
inline DdpmSchedule ddpm_schedule_linear(int train_steps, double beta_start, double beta_end) {
  LVLA_CHECK(train_steps >= 1, "ddpm_schedule_linear: train_steps must be >= 1, got ", train_steps);
  LVLA_CHECK(beta_start > 0.0 && beta_start < 1.0,
             "ddpm_schedule_linear: beta_start must be in (0, 1), got ", beta_start);
  LVLA_CHECK(beta_end >= beta_start && beta_end < 1.0, "ddpm_schedule_linear: beta_end must be in ",
             "[beta_start (", beta_start, "), 1), got ", beta_end);
  DdpmSchedule schedule;
  schedule.train_steps = train_steps;
  schedule.betas.assign(static_cast<std::size_t>(train_steps) + 1, 0.0);
  for (int k = 1; k <= train_steps; ++k) {
    const double frac = train_steps == 1 ? 0.0 : double(k - 1) / double(train_steps - 1);
    schedule.betas[k] = beta_start + frac * (beta_end - beta_start);
  }
  detail::ddpm_fill_alpha_bars(schedule);
  return schedule;
}

/// \brief Cosine schedule (Nichol & Dhariwal 2021 eq. 17): with
/// f(u) = cos^2((u + s) / (1 + s) * pi / 2), beta_k = min(1 - f(k/T) / f((k-1)/T), max_beta), so
/// alpha_bar_k = f(k/T) / f(0) wherever no clipping happened (the last step, where f(1) = 0,
/// is always clipped: alpha_bar_T = (1 - max_beta) alpha_bar_{T-1}).
/// \param train_steps  T >= 1
/// \param offset       s > 0 (paper: 0.008)
/// \param max_beta     clip, in (0, 1) (paper: 0.999)
inline DdpmSchedule ddpm_schedule_cosine(int train_steps, double offset = 0.008,
                                         double max_beta = 0.999) {
  LVLA_CHECK(train_steps >= 1, "ddpm_schedule_cosine: train_steps must be >= 1, got ", train_steps);
  LVLA_CHECK(offset > 0.0 && std::isfinite(offset),
             "ddpm_schedule_cosine: offset s must be finite and > 0, got ", offset);
  LVLA_CHECK(max_beta > 0.0 && max_beta < 1.0,
             "ddpm_schedule_cosine: max_beta must be in (0, 1), got ", max_beta);
  DdpmSchedule schedule;
  schedule.train_steps = train_steps;
  schedule.betas.assign(static_cast<std::size_t>(train_steps) + 1, 0.0);
  const double T = static_cast<double>(train_steps);
  for (int k = 1; k <= train_steps; ++k) {
    const double ratio =
        detail::cosine_curve(k / T, offset) / detail::cosine_curve((k - 1) / T, offset);
    schedule.betas[k] = std::min(1.0 - ratio, max_beta);
  }
  detail::ddpm_fill_alpha_bars(schedule);
  return schedule;
}

/// \brief The schedule a (validated) DDPM/DDIM config describes.
/// \param config  kind DDPM or DDIM
inline DdpmSchedule ddpm_make_schedule(const SchedulerConfig& config) {
  LVLA_CHECK(config.kind == SchedulerKind::DDPM || config.kind == SchedulerKind::DDIM,
             "ddpm_make_schedule: config.kind must be ddpm or ddim, got ",
             scheduler_kind_name(config.kind));
  scheduler_config_validate(config);
  if (config.beta_schedule == BetaSchedule::Linear)
    return ddpm_schedule_linear(config.train_steps, config.beta_start, config.beta_end);
  return ddpm_schedule_cosine(config.train_steps, config.cosine_offset, config.max_beta);
}

/// \brief The time value the network is conditioned on for step k: t = k / T.
/// \param k            step in [0, T]
/// \param train_steps  T >= 1
inline double ddpm_time_value(int k, int train_steps) {
  LVLA_CHECK(train_steps >= 1, "ddpm_time_value: train_steps must be >= 1, got ", train_steps);
  LVLA_CHECK(k >= 0 && k <= train_steps, "ddpm_time_value: k must be in [0, ", train_steps,
             "], got ", k);
  return static_cast<double>(k) / static_cast<double>(train_steps);
}

/// \brief The step k of a time value t = k / T; throws unless t * T is an integer in [0, T]
/// (within 1e-6), so that a flow-style continuous time is never silently rounded.
/// \param t            time value in [0, 1]
/// \param train_steps  T >= 1
inline int ddpm_step_index(double t, int train_steps) {
  LVLA_CHECK(train_steps >= 1, "ddpm_step_index: train_steps must be >= 1, got ", train_steps);
  const double scaled = t * static_cast<double>(train_steps);
  LVLA_CHECK(std::isfinite(t) && scaled > -0.5 && scaled < train_steps + 0.5,
             "ddpm_step_index: t must be k / T for an integer k in [0, ", train_steps, "], got ",
             t);
  const int k = static_cast<int>(std::lround(scaled));
  LVLA_CHECK(std::fabs(scaled - k) <= 1e-6, "ddpm_step_index: t must be k / T (T = ", train_steps,
             ") for an integer k, got t = ", t, " (t * T = ", scaled, ")");
  return k;
}

/// \brief The inference grid: N + 1 steps k_i = T - round(i T / N), i = 0..N ("trailing"
/// spacing: starts at k = T, the noisiest step, ends at k = 0). N = T visits every step.
/// \param train_steps      T >= 1
/// \param inference_steps  N in [1, T]
inline std::vector<int> ddpm_timesteps(int train_steps, int inference_steps) {
  LVLA_CHECK(train_steps >= 1, "ddpm_timesteps: train_steps must be >= 1, got ", train_steps);
  LVLA_CHECK(inference_steps >= 1 && inference_steps <= train_steps,
             "ddpm_timesteps: inference_steps must be in [1, train_steps = ", train_steps,
             "], got ", inference_steps);
  std::vector<int> steps(static_cast<std::size_t>(inference_steps) + 1);
  const long long T = train_steps, N = inference_steps;
  // round(i T / N) in integers, halves rounded up; strictly decreasing because T / N >= 1.
  for (long long i = 0; i <= N; ++i) steps[i] = static_cast<int>(T - (2 * i * T + N) / (2 * N));
  return steps;
}

/// \brief Forward noising x_k = sqrt(alpha_bar_k) y + sqrt(1 - alpha_bar_k) eps (Ho eq. 4).
/// \param schedule  the tables
/// \param y         clean actions   // (H, D)
/// \param eps       standard noise  // (H, D)
/// \param k         step in [0, T]
/// \param x_k       output, resized to (H, D); may alias y or eps
template <class S>
void ddpm_add_noise(const DdpmSchedule& schedule, const detail::NoDeduce<CRef<S>>& y,
                    const detail::NoDeduce<CRef<S>>& eps, int k, Mat<S>& x_k) {
  detail::check_same_shape("ddpm_add_noise", "y", y.rows(), y.cols(), "eps", eps.rows(),
                           eps.cols());
  LVLA_CHECK(k >= 0 && k <= schedule.train_steps &&
                 schedule.alpha_bars.size() == static_cast<std::size_t>(schedule.train_steps) + 1,
             "ddpm_add_noise: step k must be in [0, ", schedule.train_steps, "], got ", k);
  const double alpha_bar = schedule.alpha_bars[k];
  detail::affine_combine<S>(y, eps, std::sqrt(alpha_bar), std::sqrt(1.0 - alpha_bar), x_k);
}

/// \brief Ancestral DDPM step from k to k_prev < k with the epsilon prediction, in place:
/// y_hat = (x - sqrt(1 - ab_k) eps_hat) / sqrt(ab_k) (clamped if clip > 0), then
/// x <- sqrt(ab_p) b / (1 - ab_k) y_hat + sqrt(1 - b) (1 - ab_p) / (1 - ab_k) x + sigma z with
/// b = 1 - ab_k / ab_p and sigma^2 = (1 - ab_p) / (1 - ab_k) b (Ho eqs. 6-7 with
/// ab = alpha_bar, ab_p = alpha_bar_{k_prev}; b = beta_k when k_prev = k - 1).
/// z ~ N(0, I) is drawn row by row only when sigma > 0 (never on the last step to k_prev = 0).
/// \param schedule     the tables
/// \param x            x_k in, x_{k_prev} out  // (H, D)
/// \param eps_pred     the network's eps_hat(x_k, k / T)  // (H, D)
/// \param k            current step, in [1, T]
/// \param k_prev       next step, in [0, k)
/// \param rng          source of z
/// \param clip         > 0: clamp y_hat to [-clip, clip]; 0: no clamp
template <class S>
void ddpm_step(const DdpmSchedule& schedule, Mat<S>& x, const detail::NoDeduce<CRef<S>>& eps_pred,
               int k, int k_prev, Rng& rng, double clip = 0.0) {
  detail::check_same_shape("ddpm_step", "x", x.rows(), x.cols(), "eps_pred", eps_pred.rows(),
                           eps_pred.cols());
  detail::ddpm_check_step_pair("ddpm_step", schedule, k, k_prev);
  const double ab = schedule.alpha_bars[k];
  const double ab_prev = schedule.alpha_bars[k_prev];
  const double beta = 1.0 - ab / ab_prev;
  const double coef_y = std::sqrt(ab_prev) * beta / (1.0 - ab);
  const double coef_x = std::sqrt(1.0 - beta) * (1.0 - ab_prev) / (1.0 - ab);
  const double sigma = std::sqrt(std::max(0.0, (1.0 - ab_prev) / (1.0 - ab) * beta));
  const double sqrt_ab = std::sqrt(ab), sqrt_1m_ab = std::sqrt(1.0 - ab);
  for (Index i = 0; i < x.rows(); ++i)
    for (Index j = 0; j < x.cols(); ++j) {
      const double xk = static_cast<double>(x(i, j));
      const double y_hat = detail::clip_value(
          (xk - sqrt_1m_ab * static_cast<double>(eps_pred(i, j))) / sqrt_ab, clip);
      double next = coef_y * y_hat + coef_x * xk;
      if (sigma > 0.0) next += sigma * rng.normal();
      x(i, j) = static_cast<S>(next);
    }
}

/// \brief DDIM step from k to k_prev < k with the epsilon prediction, in place (Song et al.
/// 2021 eq. 12): x <- sqrt(ab_p) y_hat + sqrt(1 - ab_p - sigma^2) eps_hat + sigma z with
/// sigma = eta sqrt((1 - ab_p) / (1 - ab_k)) sqrt(1 - ab_k / ab_p). eta = 0 is deterministic
/// (no draws); eta = 1 is the DDPM step. With clip > 0, y_hat is clamped and eps_hat recomputed
/// from x and the clamped y_hat. z is drawn row by row only when sigma > 0.
/// \param schedule  the tables
/// \param x         x_k in, x_{k_prev} out  // (H, D)
/// \param eps_pred  the network's eps_hat(x_k, k / T)  // (H, D)
/// \param k         current step, in [1, T]
/// \param k_prev    next step, in [0, k)
/// \param eta       in [0, 1]
/// \param rng       source of z
/// \param clip      > 0: clamp y_hat to [-clip, clip]; 0: no clamp
template <class S>
void ddim_step(const DdpmSchedule& schedule, Mat<S>& x, const detail::NoDeduce<CRef<S>>& eps_pred,
               int k, int k_prev, double eta, Rng& rng, double clip = 0.0) {
  detail::check_same_shape("ddim_step", "x", x.rows(), x.cols(), "eps_pred", eps_pred.rows(),
                           eps_pred.cols());
  detail::ddpm_check_step_pair("ddim_step", schedule, k, k_prev);
  LVLA_CHECK(eta >= 0.0 && eta <= 1.0, "ddim_step: eta must be in [0, 1], got ", eta);
  const double ab = schedule.alpha_bars[k];
  const double ab_prev = schedule.alpha_bars[k_prev];
  const double sigma =
      eta * std::sqrt((1.0 - ab_prev) / (1.0 - ab)) * std::sqrt(std::max(0.0, 1.0 - ab / ab_prev));
  const double coef_eps = std::sqrt(std::max(0.0, 1.0 - ab_prev - sigma * sigma));
  const double sqrt_ab = std::sqrt(ab), sqrt_1m_ab = std::sqrt(1.0 - ab);
  const double sqrt_ab_prev = std::sqrt(ab_prev);
  for (Index i = 0; i < x.rows(); ++i)
    for (Index j = 0; j < x.cols(); ++j) {
      const double xk = static_cast<double>(x(i, j));
      double eps_hat = static_cast<double>(eps_pred(i, j));
      double y_hat = (xk - sqrt_1m_ab * eps_hat) / sqrt_ab;
      if (clip > 0.0) {
        y_hat = detail::clip_value(y_hat, clip);
        eps_hat = (xk - sqrt_ab * y_hat) / sqrt_1m_ab;
      }
      double next = sqrt_ab_prev * y_hat + coef_eps * eps_hat;
      if (sigma > 0.0) next += sigma * rng.normal();
      x(i, j) = static_cast<S>(next);
    }
}

}  // namespace lvla
