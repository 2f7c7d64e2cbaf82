// Tests of lvla/diffusion: closed-form schedule values, the statistics of the training-time
// draw, and toy targets whose exact velocity / epsilon predictor is known in closed form,
// sampled through NoiseScheduler and compared with the exact law of the sampler's output.
//
// Statistical checks use fixed seeds and a 5-sigma band computed from the sample count, so each
// is deterministic, and a wrong convention (swapped t, wrong grid, wrong posterior) moves the
// statistic by many sigma.
#include <algorithm>
#include <catch2/catch.hpp>
#include <cmath>
#include <vector>

#include "lvla/diffusion/diffusion.hpp"

namespace {

using Catch::Matchers::Contains;
using lvla::BetaSchedule;
using lvla::Mat;
using lvla::NoiseScheduler;
using lvla::Rng;
using lvla::SchedulerConfig;
using lvla::SchedulerKind;

constexpr double kPi = 3.14159265358979323846;

/// A per-dimension Gaussian target y_j ~ N(mean_j, std_j^2).
struct GaussianTarget {
  std::vector<double> mean;
  std::vector<double> std;
};

/// Exact flow-matching velocity for a Gaussian target under x_t = t eps + (1 - t) y:
/// v = E[eps - y | x_t] = E[eps | x] - E[y | x], both linear in x (jointly Gaussian).
template <class S>
void exact_flow_velocity(const GaussianTarget& target, const Mat<S>& x, double t, Mat<S>& out) {
  lvla::ensure_shape(out, x.rows(), x.cols());
  for (lvla::Index j = 0; j < x.cols(); ++j) {
    const double m = target.mean[j], s2 = target.std[j] * target.std[j];
    const double c = (1 - t) * (1 - t) * s2 + t * t;  // Var(x_t)
    for (lvla::Index i = 0; i < x.rows(); ++i) {
      const double dev = static_cast<double>(x(i, j)) - (1 - t) * m;
      const double e_eps = t / c * dev;
      const double e_y = m + (1 - t) * s2 / c * dev;
      out(i, j) = static_cast<S>(e_eps - e_y);
    }
  }
}

/// Exact epsilon predictor E[eps | x_k] for a Gaussian target under
/// x_k = a y + b eps, a = sqrt(alpha_bar), b = sqrt(1 - alpha_bar).
template <class S>
void exact_gaussian_eps(const GaussianTarget& target, double alpha_bar, const Mat<S>& x,
                        Mat<S>& out) {
  lvla::ensure_shape(out, x.rows(), x.cols());
  const double a = std::sqrt(alpha_bar), b = std::sqrt(1 - alpha_bar);
  for (lvla::Index j = 0; j < x.cols(); ++j) {
    const double m = target.mean[j], s2 = target.std[j] * target.std[j];
    const double g = b / (a * a * s2 + b * b);
    for (lvla::Index i = 0; i < x.rows(); ++i)
      out(i, j) = static_cast<S>(g * (static_cast<double>(x(i, j)) - a * m));
  }
}

/// Exact epsilon predictor for a 1-D two-point target P(y = points[i]) = weights[i]:
/// E[y | x] is the posterior-weighted mean of the points (log-sum-exp for stability).
template <class S>
void exact_two_point_eps(const double points[2], const double weights[2], double alpha_bar,
                         const Mat<S>& x, Mat<S>& out) {
  lvla::ensure_shape(out, x.rows(), x.cols());
  const double a = std::sqrt(alpha_bar), b = std::sqrt(1 - alpha_bar);
  for (lvla::Index i = 0; i < x.rows(); ++i)
    for (lvla::Index j = 0; j < x.cols(); ++j) {
      const double xv = static_cast<double>(x(i, j));
      double logit[2];
      for (int p = 0; p < 2; ++p) {
        const double d = (xv - a * points[p]) / b;
        logit[p] = std::log(weights[p]) - 0.5 * d * d;
      }
      const double top = std::max(logit[0], logit[1]);
      const double r0 = std::exp(logit[0] - top), r1 = std::exp(logit[1] - top);
      const double y_mean = (r0 * points[0] + r1 * points[1]) / (r0 + r1);
      out(i, j) = static_cast<S>((xv - a * y_mean) / b);
    }
}

/// Law N(mean, var) of one coordinate.
struct Moments {
  double mean = 0.0;
  double var = 1.0;
};

/// Exact law of the DDIM-form chain x' = sqrt(ab') y_hat + sqrt(1 - ab' - sigma^2) eps_hat +
/// sigma z (Song et al. eq. 12, sigma = eta * ...) under the exact Gaussian eps predictor,
/// started from N(0, 1) at steps[0]. eta = 1 is the DDPM posterior step written in DDIM form,
/// a different formula from the library's (Ho eq. 7), so it is an independent reference.
Moments gaussian_chain_law(const std::vector<double>& alpha_bars, const std::vector<int>& steps,
                           double m, double s, double eta) {
  Moments law;
  for (std::size_t i = 0; i + 1 < steps.size(); ++i) {
    const double ab = alpha_bars[steps[i]], abp = alpha_bars[steps[i + 1]];
    const double a = std::sqrt(ab), b = std::sqrt(1 - ab), ap = std::sqrt(abp);
    const double sigma2 = eta * eta * (1 - abp) / (1 - ab) * (1 - ab / abp);
    const double d = std::sqrt(std::max(0.0, 1 - abp - sigma2));
    const double g = b / (a * a * s * s + b * b);
    // eps_hat = g (x - a m), y_hat = (x - b eps_hat) / a, so x' = L x + M + sigma z.
    const double L = ap * (1 - b * g) / a + d * g;
    const double M = ap * b * g * m - d * g * a * m;
    law.mean = L * law.mean + M;
    law.var = L * L * law.var + sigma2;
  }
  return law;
}

/// Exact law of openpi's Euler chain (t_i = 1 - i / N, x += -1/N v) under the exact Gaussian
/// velocity, started from N(0, 1): v = A(t) (x - (1 - t) m) - m is linear in x.
Moments flow_euler_chain_law(int steps, double m, double s) {
  Moments law;
  const double dt = -1.0 / steps;
  for (int i = 0; i < steps; ++i) {
    const double t = 1.0 - static_cast<double>(i) / steps;
    const double c = (1 - t) * (1 - t) * s * s + t * t;
    const double A = (t - (1 - t) * s * s) / c;
    law.mean = (1 + dt * A) * law.mean + dt * (-A * (1 - t) * m - m);
    law.var = (1 + dt * A) * (1 + dt * A) * law.var;
  }
  return law;
}

/// Sample mean and (unbiased) variance of column j.
template <class S>
Moments column_moments(const Mat<S>& x, lvla::Index j) {
  const double n = static_cast<double>(x.rows());
  double sum = 0.0;
  for (lvla::Index i = 0; i < x.rows(); ++i) sum += static_cast<double>(x(i, j));
  const double mean = sum / n;
  double ss = 0.0;
  for (lvla::Index i = 0; i < x.rows(); ++i) {
    const double d = static_cast<double>(x(i, j)) - mean;
    ss += d * d;
  }
  return Moments{mean, ss / (n - 1)};
}

/// Checks the sample moments of every column against an exact Gaussian law, within 5 sigma of
/// the sampling error: sd(mean) = sqrt(var / n), sd(var) = var sqrt(2 / (n - 1)) (Gaussian).
template <class S>
void check_gaussian_moments(const Mat<S>& x, const std::vector<Moments>& exact) {
  const double n = static_cast<double>(x.rows());
  for (lvla::Index j = 0; j < x.cols(); ++j) {
    const Moments got = column_moments(x, j);
    const double tol_mean = 5.0 * std::sqrt(exact[j].var / n);
    const double tol_var = 5.0 * exact[j].var * std::sqrt(2.0 / (n - 1));
    INFO("column " << j << ": sample mean " << got.mean << " vs exact " << exact[j].mean << " (tol "
                   << tol_mean << "), sample var " << got.var << " vs exact " << exact[j].var
                   << " (tol " << tol_var << ")");
    CHECK(std::fabs(got.mean - exact[j].mean) < tol_mean);
    CHECK(std::fabs(got.var - exact[j].var) < tol_var);
  }
}

/// The alpha_bar the scheduler uses for a DDPM time value t = k / T.
double alpha_bar_at(const NoiseScheduler<double>& sched, double t) {
  return sched.ddpm_schedule().alpha_bars[lvla::ddpm_step_index(t, sched.config().train_steps)];
}

SchedulerConfig ddpm_config(SchedulerKind kind, int train_steps, int inference_steps,
                            BetaSchedule schedule) {
  SchedulerConfig c;
  c.kind = kind;
  c.train_steps = train_steps;
  c.inference_steps = inference_steps;
  c.beta_schedule = schedule;
  return c;
}

}  // namespace

// ---- flow matching: closed forms ----------------------------------------------------------

TEMPLATE_TEST_CASE("flow matching add_noise and target follow x_t = t eps + (1 - t) y, u = eps - y",
                   "[diffusion]", float, double) {
  using S = TestType;
  Mat<S> y(3, 2), eps(3, 2);  // (H, D)
  y << 0.5, -1.0, 2.0, 0.25, -0.75, 1.5;
  eps << 1.0, 0.5, -2.0, 0.0, 0.3, -1.2;
  const NoiseScheduler<S> sched;  // default: flow matching
  REQUIRE(sched.kind() == SchedulerKind::FlowMatching);
  const double tol = std::is_same<S, float>::value ? 1e-6 : 1e-15;
  for (double t : {0.0, 0.25, 0.6004, 1.0}) {
    Mat<S> x_t, u;  // (H, D)
    sched.add_noise(y, eps, t, x_t);
    sched.target(y, eps, t, u);
    REQUIRE(x_t.rows() == 3);
    REQUIRE(x_t.cols() == 2);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 2; ++j) {
        CHECK(std::fabs(double(x_t(i, j)) - (t * double(eps(i, j)) + (1 - t) * double(y(i, j)))) <
              tol);
        CHECK(std::fabs(double(u(i, j)) - (double(eps(i, j)) - double(y(i, j)))) < tol);
      }
  }
  // The free functions agree with the scheduler, and outputs may alias an input.
  Mat<S> x_free;
  lvla::flow_add_noise<S>(y, eps, 0.25, x_free);
  Mat<S> x_sched;
  sched.add_noise(y, eps, 0.25, x_sched);
  CHECK((x_free - x_sched).cwiseAbs().maxCoeff() == S(0));
  Mat<S> alias = y;
  sched.add_noise(alias, eps, 0.25, alias);
  CHECK((alias - x_sched).cwiseAbs().maxCoeff() == S(0));
}

TEST_CASE("flow matching time grid is openpi's Euler loop: 1, 1 - 1/N, ..., 0", "[diffusion]") {
  for (int steps : {1, 2, 3, 7, 10, 50, 100, 1000}) {
    const std::vector<double> grid = lvla::flow_timesteps(steps);
    INFO("steps = " << steps);
    REQUIRE(grid.size() == static_cast<std::size_t>(steps) + 1);
    for (int i = 0; i <= steps; ++i)
      CHECK(std::fabs(grid[i] - (1.0 - static_cast<double>(i) / steps)) < 1e-12);
  }
  SchedulerConfig c;
  c.inference_steps = 10;
  const NoiseScheduler<double> sched(c);
  CHECK(sched.num_inference_steps() == 10);
  CHECK(sched.timesteps().size() == 11u);
  CHECK(sched.timesteps().front() == 1.0);
  CHECK(std::fabs(sched.timesteps()[1] - 0.9) < 1e-15);
  CHECK(std::fabs(sched.timesteps().back()) < 1e-12);
}

TEST_CASE("flow matching training time is Beta(1.5, 1) * 0.999 + 0.001", "[diffusion]") {
  // Beta(a, b): mean a / (a + b) = 0.6, variance ab / ((a + b)^2 (a + b + 1)) = 0.0685714;
  // t = 0.999 X + 0.001 has mean 0.6004 and variance 0.999^2 * 0.0685714 = 0.0684344.
  const double a = 1.5, b = 1.0;
  const double beta_mean = a / (a + b), beta_var = a * b / ((a + b) * (a + b) * (a + b + 1));
  const double exact_mean = 0.999 * beta_mean + 0.001, exact_var = 0.999 * 0.999 * beta_var;
  const NoiseScheduler<float> sched;
  Rng rng(20240611);
  const int n = 1000000;
  std::vector<double> t(n);
  for (double& v : t) v = sched.sample_time(rng);
  double sum = 0.0;
  for (double v : t) sum += v;
  const double mean = sum / n;
  double ss = 0.0;
  for (double v : t) ss += (v - mean) * (v - mean);
  const double var = ss / (n - 1);
  // sd(mean) = sqrt(var / n); t in [0, 1] so Var((t - mu)^2) <= E[(t - mu)^2] = var and
  // sd(sample var) <= sqrt(var / n).
  const double tol = 5.0 * std::sqrt(exact_var / n);
  INFO("sample mean " << mean << " vs " << exact_mean << ", sample var " << var << " vs "
                      << exact_var << ", tol " << tol);
  CHECK(std::fabs(mean - exact_mean) < tol);
  CHECK(std::fabs(var - exact_var) < tol);
  CHECK(*std::min_element(t.begin(), t.end()) >= 0.001);
  CHECK(*std::max_element(t.begin(), t.end()) <= 1.0);
  // The CDF of Beta(1.5, 1) is x^1.5: P(t <= q) = ((q - 0.001) / 0.999)^1.5; binomial
  // sd <= 0.5 / sqrt(n).
  for (double q : {0.1, 0.3, 0.5, 0.7, 0.9}) {
    const double frac =
        static_cast<double>(std::count_if(t.begin(), t.end(), [q](double v) { return v <= q; })) /
        n;
    const double exact = std::pow((q - 0.001) / 0.999, 1.5);
    INFO("P(t <= " << q << "): sample " << frac << " vs exact " << exact);
    CHECK(std::fabs(frac - exact) < 5.0 * 0.5 / std::sqrt(double(n)));
  }
}

// ---- DDPM / DDIM: closed forms ------------------------------------------------------------

TEST_CASE("DDPM linear schedule: closed-form betas and alpha_bars", "[diffusion]") {
  // T = 3 from 0.1 to 0.3: betas 0.1, 0.2, 0.3; alpha_bar 0.9, 0.9 * 0.8 = 0.72, 0.72 * 0.7.
  const lvla::DdpmSchedule small = lvla::ddpm_schedule_linear(3, 0.1, 0.3);
  REQUIRE(small.train_steps == 3);
  REQUIRE(small.betas.size() == 4u);
  REQUIRE(small.alpha_bars.size() == 4u);
  CHECK(small.betas[0] == 0.0);
  CHECK(small.alpha_bars[0] == 1.0);
  const double betas[] = {0.0, 0.1, 0.2, 0.3}, alpha_bars[] = {1.0, 0.9, 0.72, 0.504};
  for (int k = 1; k <= 3; ++k) {
    CHECK(std::fabs(small.betas[k] - betas[k]) < 1e-15);
    CHECK(std::fabs(small.alpha_bars[k] - alpha_bars[k]) < 1e-15);
  }
  // Ho et al.'s T = 1000 schedule: endpoints 1e-4 and 0.02, constant increments, and the
  // well-known terminal alpha_bar_T = exp(sum log(1 - beta)) = 4.0358e-5 (the series
  // -sum beta - sum beta^2 / 2 - sum beta^3 / 3 gives exp(-10.1177) = 4.036e-5).
  const lvla::DdpmSchedule ho = lvla::ddpm_schedule_linear(1000, 1e-4, 0.02);
  CHECK(std::fabs(ho.betas[1] - 1e-4) < 1e-16);
  CHECK(std::fabs(ho.betas[1000] - 0.02) < 1e-16);
  const double step = (0.02 - 1e-4) / 999.0;
  for (int k = 2; k <= 1000; ++k) CHECK(std::fabs(ho.betas[k] - ho.betas[k - 1] - step) < 1e-15);
  CHECK(std::fabs(ho.alpha_bars[1000] / 4.0358e-5 - 1.0) < 1e-4);
  // T = 1 takes beta_start (as linspace(start, end, 1) does).
  CHECK(lvla::ddpm_schedule_linear(1, 0.2, 0.4).betas[1] == 0.2);
}

TEST_CASE("DDPM cosine schedule: alpha_bar_k = f(k/T) / f(0), last beta clipped", "[diffusion]") {
  const double s = 0.008;
  const auto f = [s](double u) {
    const double c = std::cos((u + s) / (1 + s) * kPi / 2);
    return c * c;
  };
  for (int T : {1, 10, 100, 1000}) {
    INFO("T = " << T);
    const lvla::DdpmSchedule sch = lvla::ddpm_schedule_cosine(T, s, 0.999);
    REQUIRE(sch.alpha_bars.size() == static_cast<std::size_t>(T) + 1);
    for (int k = 1; k < T; ++k) {
      CHECK(std::fabs(sch.alpha_bars[k] - f(double(k) / T) / f(0.0)) < 1e-12);
      CHECK(sch.alpha_bars[k] < sch.alpha_bars[k - 1]);
    }
    // f(1) = 0, so 1 - f(1) / f(1 - 1/T) = 1 is clipped to max_beta.
    CHECK(sch.betas[T] == 0.999);
    CHECK(std::fabs(sch.alpha_bars[T] - 0.001 * sch.alpha_bars[T - 1]) < 1e-18);
  }
  // Half way through, the paper's curve: cos^2(0.508 / 1.008 * pi / 2) / cos^2(0.008 / 1.008 *
  // pi / 2) = 0.49384 (alpha_bar falls roughly linearly in the middle, its design goal).
  const lvla::DdpmSchedule sch = lvla::ddpm_schedule_cosine(1000);
  CHECK(std::fabs(sch.alpha_bars[500] - 0.49384) < 1e-4);
}

TEST_CASE("DDPM add_noise, target and the time value t = k / T", "[diffusion]") {
  SchedulerConfig c = ddpm_config(SchedulerKind::DDPM, 3, 3, BetaSchedule::Linear);
  c.beta_start = 0.1;
  c.beta_end = 0.3;
  const NoiseScheduler<double> sched(c);
  Mat<double> y(2, 2), eps(2, 2);  // (H, D)
  y << 0.5, -1.0, 2.0, 0.25;
  eps << 1.0, 0.5, -2.0, 0.0;
  const double alpha_bars[] = {1.0, 0.9, 0.72, 0.504};
  for (int k = 1; k <= 3; ++k) {
    const double t = k / 3.0;
    Mat<double> x_t, target;  // (H, D)
    sched.add_noise(y, eps, t, x_t);
    sched.target(y, eps, t, target);
    const Mat<double> expected =
        std::sqrt(alpha_bars[k]) * y + std::sqrt(1 - alpha_bars[k]) * eps;  // (H, D)
    CHECK((x_t - expected).cwiseAbs().maxCoeff() < 1e-15);
    CHECK((target - eps).cwiseAbs().maxCoeff() == 0.0);
  }
  CHECK(lvla::ddpm_time_value(37, 100) == 0.37);
  for (int k = 0; k <= 100; ++k)
    CHECK(lvla::ddpm_step_index(lvla::ddpm_time_value(k, 100), 100) == k);

  // Training draws k uniformly in {1..T}: every value is k / T, each k with frequency 1 / T.
  const NoiseScheduler<double> ten(ddpm_config(SchedulerKind::DDPM, 10, 10, BetaSchedule::Cosine));
  Rng rng(7);
  const int n = 100000;
  std::vector<int> counts(11, 0);
  for (int i = 0; i < n; ++i) {
    const double t = ten.sample_time(rng);
    const double scaled = t * 10.0;
    REQUIRE(std::fabs(scaled - std::round(scaled)) < 1e-12);
    ++counts[static_cast<int>(std::lround(scaled))];
  }
  CHECK(counts[0] == 0);
  const double expected = n / 10.0, tol = 5.0 * std::sqrt(n * 0.1 * 0.9);
  for (int k = 1; k <= 10; ++k) {
    INFO("k = " << k << ": " << counts[k] << " draws, expected " << expected << " +- " << tol);
    CHECK(std::fabs(counts[k] - expected) < tol);
  }
}

TEST_CASE("DDPM/DDIM inference grid: trailing spacing from k = T to 0", "[diffusion]") {
  CHECK(lvla::ddpm_timesteps(100, 10) ==
        std::vector<int>{100, 90, 80, 70, 60, 50, 40, 30, 20, 10, 0});
  CHECK(lvla::ddpm_timesteps(10, 3) == std::vector<int>{10, 7, 3, 0});
  CHECK(lvla::ddpm_timesteps(7, 1) == std::vector<int>{7, 0});
  for (int T = 1; T <= 60; ++T)
    for (int N = 1; N <= T; ++N) {
      const std::vector<int> g = lvla::ddpm_timesteps(T, N);
      REQUIRE(g.size() == static_cast<std::size_t>(N) + 1);
      REQUIRE(g.front() == T);
      REQUIRE(g.back() == 0);
      for (int i = 0; i < N; ++i) REQUIRE(g[i] > g[i + 1]);
    }
  const NoiseScheduler<double> sched(
      ddpm_config(SchedulerKind::DDIM, 100, 10, BetaSchedule::Cosine));
  REQUIRE(sched.timesteps().size() == 11u);
  for (int i = 0; i <= 10; ++i) CHECK(sched.timesteps()[i] == (100 - 10 * i) / 100.0);
}

TEST_CASE("DDPM and DDIM steps clamp the predicted clean sample when clip_denoised > 0",
          "[diffusion]") {
  // Stepping from k to 0 returns y_hat itself (alpha_bar_0 = 1: the y_hat coefficient is 1, the
  // x coefficient and sigma are 0), so with eps_hat = 0 the result is clamp(x / sqrt(ab_k)).
  for (SchedulerKind kind : {SchedulerKind::DDPM, SchedulerKind::DDIM}) {
    SchedulerConfig c = ddpm_config(kind, 100, 10, BetaSchedule::Cosine);
    c.clip_denoised = 1.0;
    const NoiseScheduler<double> sched(c);
    const double ab = sched.ddpm_schedule().alpha_bars[10];
    Mat<double> x(1, 3);  // (H, D)
    x << -5.0, 0.3, 5.0;
    const Mat<double> eps_pred = Mat<double>::Zero(1, 3);  // (H, D)
    Rng rng(1);
    sched.step(x, eps_pred, 0.1, 0.0, rng);
    CHECK(x(0, 0) == -1.0);
    CHECK(std::fabs(x(0, 1) - 0.3 / std::sqrt(ab)) < 1e-14);
    CHECK(x(0, 2) == 1.0);
  }
}

// ---- toy targets with exact predictors ----------------------------------------------------

TEST_CASE("flow matching Euler sampler: exact law on a 2-D Gaussian, converging to the target",
          "[diffusion]") {
  const GaussianTarget target{{0.5, -1.0}, {0.3, 2.0}};
  const int n = 100000;
  Rng rng(11);
  Mat<double> x0(n, 2);  // (n, D): n independent 1-step chunks
  rng.fill_normal(x0);
  const auto velocity = [&target](const Mat<double>& x, double t, Mat<double>& out) {
    exact_flow_velocity(target, x, t, out);
  };
  // Under the exact velocity the output is a deterministic linear map x = L x0 + M of the noise,
  // with (M, L^2) from the scalar Euler recursion on t_i = 1 - i / N: check every row, then the
  // sample moments (5 sigma).
  for (int steps : {10, 100}) {
    SchedulerConfig c;
    c.inference_steps = steps;
    const NoiseScheduler<double> sched(c);
    Mat<double> x = x0;  // (n, D)
    Rng sample_rng(5);
    Rng untouched = sample_rng;
    sched.sample(x, velocity, sample_rng);
    CHECK(sample_rng.next_u64() == untouched.next_u64());  // the Euler sampler draws nothing
    std::vector<Moments> exact;
    for (int j = 0; j < 2; ++j) {
      exact.push_back(flow_euler_chain_law(steps, target.mean[j], target.std[j]));
      const double L = std::sqrt(exact[j].var), M = exact[j].mean;
      double worst = 0.0;
      for (int i = 0; i < n; ++i) worst = std::max(worst, std::fabs(x(i, j) - (L * x0(i, j) + M)));
      INFO(steps << " steps, column " << j << ": Euler law N(" << M << ", " << L * L
                 << "), target N(" << target.mean[j] << ", " << target.std[j] * target.std[j]
                 << ")");
      CHECK(worst < 1e-12);
    }
    check_gaussian_moments(x, exact);
  }
  // The Euler chain converges to the target at first order: the mean is exact on the grid and
  // the variance error falls ~10x per decade of steps.
  for (int j = 0; j < 2; ++j) {
    const double s2 = target.std[j] * target.std[j];
    const Moments coarse = flow_euler_chain_law(1000, target.mean[j], target.std[j]);
    const Moments fine = flow_euler_chain_law(10000, target.mean[j], target.std[j]);
    const double err_coarse = std::fabs(coarse.var / s2 - 1),
                 err_fine = std::fabs(fine.var / s2 - 1);
    INFO("column " << j << ": relative variance error " << err_coarse << " (1000 steps), "
                   << err_fine << " (10000 steps)");
    CHECK(std::fabs(fine.mean - target.mean[j]) < 1e-9);
    CHECK(err_fine < 1e-3);
    CHECK(err_coarse / err_fine > 5.0);
    CHECK(err_coarse / err_fine < 20.0);
  }
}

TEST_CASE("DDPM ancestral sampler: exact law on a 2-D Gaussian, converging to the target",
          "[diffusion]") {
  const GaussianTarget target{{0.5, -1.0}, {0.3, 2.0}};
  const int n = 100000;
  for (int inference_steps : {100, 20}) {
    INFO("cosine T = 100, " << inference_steps << " inference steps");
    const NoiseScheduler<double> sched(
        ddpm_config(SchedulerKind::DDPM, 100, inference_steps, BetaSchedule::Cosine));
    const auto eps_model = [&](const Mat<double>& x, double t, Mat<double>& out) {
      exact_gaussian_eps(target, alpha_bar_at(sched, t), x, out);
    };
    Rng rng(23);
    Mat<double> x(n, 2);  // (n, D)
    rng.fill_normal(x);
    sched.sample(x, eps_model, rng);
    // The output law is Gaussian (a linear-Gaussian chain); the reference is the DDIM-form chain
    // with eta = 1 on the test's own grid.
    std::vector<int> grid;
    for (int i = 0; i <= inference_steps; ++i) grid.push_back(100 - i * (100 / inference_steps));
    std::vector<Moments> exact;
    for (int j = 0; j < 2; ++j) {
      exact.push_back(gaussian_chain_law(sched.ddpm_schedule().alpha_bars, grid, target.mean[j],
                                         target.std[j], 1.0));
      INFO("column " << j << ": chain law N(" << exact[j].mean << ", " << exact[j].var
                     << "), target N(" << target.mean[j] << ", " << target.std[j] * target.std[j]
                     << ")");
      CHECK(exact[j].var > 0.5 * target.std[j] * target.std[j]);
    }
    check_gaussian_moments(x, exact);
  }
  // With every step of a cosine schedule, the chain's law reaches the target at first order in
  // 1 / T (the posterior variance beta_tilde ignores Var(y | x_k), so the variance is low).
  for (int j = 0; j < 2; ++j) {
    const double s2 = target.std[j] * target.std[j];
    double err[2], mean_err = 0.0;
    for (int r = 0; r < 2; ++r) {
      const int T = r == 0 ? 1000 : 10000;
      std::vector<int> all(T + 1);
      for (int i = 0; i <= T; ++i) all[i] = T - i;
      const Moments law = gaussian_chain_law(lvla::ddpm_schedule_cosine(T).alpha_bars, all,
                                             target.mean[j], target.std[j], 1.0);
      err[r] = std::fabs(law.var / s2 - 1);
      mean_err = std::fabs(law.mean - target.mean[j]);
    }
    INFO("column " << j << ": relative variance error " << err[0] << " (T = 1000), " << err[1]
                   << " (T = 10000), mean error " << mean_err);
    CHECK(mean_err < 1e-3);
    CHECK(err[1] < 2e-3);
    CHECK(err[0] / err[1] > 5.0);
    CHECK(err[0] / err[1] < 20.0);
  }
}

TEST_CASE("DDIM (eta = 0): exact law on a 2-D Gaussian, converging to the target", "[diffusion]") {
  const GaussianTarget target{{0.5, -1.0}, {0.3, 2.0}};
  const int n = 100000;
  const NoiseScheduler<double> sched(
      ddpm_config(SchedulerKind::DDIM, 1000, 50, BetaSchedule::Linear));
  const auto eps_model = [&](const Mat<double>& x, double t, Mat<double>& out) {
    exact_gaussian_eps(target, alpha_bar_at(sched, t), x, out);
  };
  Rng rng(31);
  Mat<double> x(n, 2);  // (n, D)
  rng.fill_normal(x);
  const Mat<double> x0 = x;  // (n, D)
  Rng sample_rng(3);
  Rng untouched = sample_rng;
  sched.sample(x, eps_model, sample_rng);
  CHECK(sample_rng.next_u64() == untouched.next_u64());  // eta = 0 draws nothing
  std::vector<int> grid;
  for (int i = 0; i <= 50; ++i) grid.push_back(1000 - 20 * i);
  std::vector<Moments> exact;
  for (int j = 0; j < 2; ++j) {
    exact.push_back(gaussian_chain_law(sched.ddpm_schedule().alpha_bars, grid, target.mean[j],
                                       target.std[j], 0.0));
    // Deterministic: every sample is L x0 + M.
    const double L = std::sqrt(exact[j].var), M = exact[j].mean;
    double worst = 0.0;
    for (int i = 0; i < n; ++i) worst = std::max(worst, std::fabs(x(i, j) - (L * x0(i, j) + M)));
    INFO("column " << j << ": DDIM law N(" << M << ", " << L * L << "), target N(" << target.mean[j]
                   << ", " << target.std[j] * target.std[j] << ")");
    CHECK(worst < 1e-9);
  }
  check_gaussian_moments(x, exact);
  // Every step of a cosine schedule: first-order convergence in 1 / T.
  for (int j = 0; j < 2; ++j) {
    const double s2 = target.std[j] * target.std[j];
    double err[2], mean_err = 0.0;
    for (int r = 0; r < 2; ++r) {
      const int T = r == 0 ? 1000 : 10000;
      std::vector<int> all(T + 1);
      for (int i = 0; i <= T; ++i) all[i] = T - i;
      const Moments law = gaussian_chain_law(lvla::ddpm_schedule_cosine(T).alpha_bars, all,
                                             target.mean[j], target.std[j], 0.0);
      err[r] = std::fabs(law.var / s2 - 1);
      mean_err = std::fabs(law.mean - target.mean[j]);
    }
    INFO("column " << j << ": relative variance error " << err[0] << " (T = 1000), " << err[1]
                   << " (T = 10000), mean error " << mean_err);
    CHECK(mean_err < 1e-3);
    CHECK(err[1] < 1e-3);
    CHECK(err[0] / err[1] > 5.0);
    CHECK(err[0] / err[1] < 20.0);
  }
}

TEST_CASE("DDIM with eta = 1 is the DDPM posterior step (Song et al. sec. 4.1)", "[diffusion]") {
  const GaussianTarget target{{0.5, -1.0}, {0.3, 2.0}};
  SchedulerConfig c = ddpm_config(SchedulerKind::DDPM, 100, 25, BetaSchedule::Linear);
  c.beta_start = 1e-3;  // Ho's schedule scaled by 1000 / T
  c.beta_end = 0.2;
  const NoiseScheduler<double> ddpm(c);
  c.kind = SchedulerKind::DDIM;
  c.ddim_eta = 1.0;
  const NoiseScheduler<double> ddim(c);
  const auto eps_model = [&](const Mat<double>& x, double t, Mat<double>& out) {
    exact_gaussian_eps(target, alpha_bar_at(ddpm, t), x, out);
  };
  Rng init(41);
  Mat<double> a(64, 2);  // (H, D)
  init.fill_normal(a);
  Mat<double> b = a;  // (H, D)
  Rng rng_a(9), rng_b(9);
  ddpm.sample(a, eps_model, rng_a);
  ddim.sample(b, eps_model, rng_b);
  CHECK((a - b).cwiseAbs().maxCoeff() < 1e-12);
  CHECK(a.cwiseAbs().maxCoeff() > 0.1);  // not a degenerate all-zero comparison
  // eta = 0 differs (it draws no noise).
  c.ddim_eta = 0.0;
  const NoiseScheduler<double> ddim0(c);
  Mat<double> d = b;  // (H, D)
  init = Rng(41);
  init.fill_normal(d);
  Rng rng_d(9);
  ddim0.sample(d, eps_model, rng_d);
  CHECK((a - d).cwiseAbs().maxCoeff() > 1e-3);
}

TEST_CASE("DDPM and DDIM sample a two-point target with the right weights", "[diffusion]") {
  // P(y = -1) = 0.25, P(y = 2) = 0.75; the exact eps predictor is nonlinear (a logistic blend).
  const double points[2] = {-1.0, 2.0}, weights[2] = {0.25, 0.75};
  // Both samplers are exact only as steps -> infinity. At these settings their weight bias,
  // measured with 1e6 samples, is below 0.001 (DDPM with every step of T = 1000; DDIM with 50
  // steps of T = 1000), small against the 5-sigma binomial band used here. (DDPM with T = 100
  // is biased by +0.0035, which a 1e5-sample test would sit on the edge of.)
  struct Case {
    SchedulerKind kind;
    int train_steps, inference_steps;
    BetaSchedule schedule;
    int samples;
  };
  for (const Case& cs : {Case{SchedulerKind::DDPM, 1000, 1000, BetaSchedule::Cosine, 20000},
                         Case{SchedulerKind::DDIM, 1000, 50, BetaSchedule::Linear, 100000}}) {
    const int n = cs.samples;
    const NoiseScheduler<double> sched(
        ddpm_config(cs.kind, cs.train_steps, cs.inference_steps, cs.schedule));
    const auto eps_model = [&](const Mat<double>& x, double t, Mat<double>& out) {
      exact_two_point_eps(points, weights, alpha_bar_at(sched, t), x, out);
    };
    Rng rng(57);
    Mat<double> x(n, 1);  // (n, 1)
    rng.fill_normal(x);
    sched.sample(x, eps_model, rng);
    // The last step returns E[y | x_k] at a small k, where the posterior is sharp: samples sit
    // on the two points.
    int near_low = 0, near_high = 0;
    for (int i = 0; i < n; ++i) {
      if (std::fabs(x(i, 0) - points[0]) < 1e-6) ++near_low;
      if (std::fabs(x(i, 0) - points[1]) < 1e-6) ++near_high;
    }
    const double on_support = double(near_low + near_high) / n;
    const double frac_high = double(near_high) / n;
    const double tol = 5.0 * std::sqrt(weights[1] * weights[0] / n);
    INFO(lvla::scheduler_kind_name(cs.kind) << ": on support " << on_support << ", P(y = 2) "
                                            << frac_high << " vs " << weights[1] << " +- " << tol);
    CHECK(on_support > 0.999);
    CHECK(std::fabs(frac_high - weights[1]) < tol);
  }
}

// ---- the common interface -----------------------------------------------------------------

TEST_CASE("every kind's training target is what the exact predictor regresses to", "[diffusion]") {
  // With per-sample times, x_t from add_noise and the target from target(), the residual of
  // the exact conditional-mean predictor must have mean 0 and be uncorrelated with any function
  // of (x_t, t) -- here the prediction and x_t. A wrong noising or target convention breaks it.
  const GaussianTarget target{{0.7}, {0.5}};
  const int batch = 40000, horizon = 2;
  for (SchedulerKind kind :
       {SchedulerKind::FlowMatching, SchedulerKind::DDPM, SchedulerKind::DDIM}) {
    const NoiseScheduler<double> sched(ddpm_config(kind, 100, 10, BetaSchedule::Cosine));
    Rng rng(71);
    std::vector<double> times;
    sched.sample_times(rng, batch, times);
    Mat<double> y(batch * horizon, 1), eps(batch * horizon, 1);  // (B * H, D)
    rng.fill_normal(y, target.std[0]);
    y.array() += target.mean[0];
    rng.fill_normal(eps);
    Mat<double> x_t, u;  // (B * H, D)
    sched.add_noise(y, eps, times, x_t);
    sched.target(y, eps, times, u);
    // The batched call equals per-sample calls.
    Mat<double> row_x, row_u;  // (H, D)
    sched.add_noise(y.middleRows(2 * horizon, horizon), eps.middleRows(2 * horizon, horizon),
                    times[2], row_x);
    sched.target(y.middleRows(2 * horizon, horizon), eps.middleRows(2 * horizon, horizon), times[2],
                 row_u);
    CHECK((row_x - x_t.middleRows(2 * horizon, horizon)).cwiseAbs().maxCoeff() == 0.0);
    CHECK((row_u - u.middleRows(2 * horizon, horizon)).cwiseAbs().maxCoeff() == 0.0);

    std::vector<double> r, rp, rx;
    Mat<double> pred;  // (H, D)
    for (int b = 0; b < batch; ++b) {
      const Mat<double> xb = x_t.middleRows(b * horizon, horizon);  // (H, D)
      if (kind == SchedulerKind::FlowMatching)
        exact_flow_velocity(target, xb, times[b], pred);
      else
        exact_gaussian_eps(target, alpha_bar_at(sched, times[b]), xb, pred);
      for (int h = 0; h < horizon; ++h) {
        const double res = u(b * horizon + h, 0) - pred(h, 0);
        r.push_back(res);
        rp.push_back(res * pred(h, 0));
        rx.push_back(res * xb(h, 0));
      }
    }
    // Rows within a sample share t but have independent (y, eps), so all B * H residual terms
    // are independent given the times; 5-sigma bands from their sample spread.
    for (const std::vector<double>* v : {&r, &rp, &rx}) {
      double sum = 0.0, sq = 0.0;
      for (double e : *v) sum += e;
      const double mean = sum / v->size();
      for (double e : *v) sq += (e - mean) * (e - mean);
      const double tol = 5.0 * std::sqrt(sq / (v->size() - 1) / v->size());
      INFO(lvla::scheduler_kind_name(kind) << ": mean " << mean << ", tol " << tol);
      CHECK(std::fabs(mean) < tol);
    }
  }
}

TEST_CASE("sample() accepts both model signatures, reuses its buffers and is step-wise",
          "[diffusion]") {
  const GaussianTarget target{{0.5, -1.0}, {0.3, 2.0}};
  for (SchedulerKind kind :
       {SchedulerKind::FlowMatching, SchedulerKind::DDPM, SchedulerKind::DDIM}) {
    const NoiseScheduler<double> sched(ddpm_config(kind, 100, 10, BetaSchedule::Cosine));
    const auto exact = [&](const Mat<double>& x, double t, Mat<double>& out) {
      if (kind == SchedulerKind::FlowMatching)
        exact_flow_velocity(target, x, t, out);
      else
        exact_gaussian_eps(target, alpha_bar_at(sched, t), x, out);
    };
    Rng init(3);
    Mat<double> x(8, 2);  // (H, D)
    init.fill_normal(x);
    const Mat<double> x0 = x;  // (H, D)

    // Output-parameter model: the library hands the same buffer and the same x every step.
    Mat<double> buffer;  // (H, D)
    std::vector<const double*> seen_out, seen_x;
    int calls = 0;
    Rng rng_a(13);
    sched.sample(
        x,
        [&](const Mat<double>& xin, double t, Mat<double>& out) {
          seen_out.push_back(out.data());
          seen_x.push_back(xin.data());
          ++calls;
          exact(xin, t, out);
        },
        rng_a, buffer);
    CHECK(calls == 10);
    CHECK(std::all_of(seen_out.begin(), seen_out.end(),
                      [&](const double* p) { return p == seen_out.front(); }));
    CHECK(std::all_of(seen_x.begin(), seen_x.end(),
                      [&](const double* p) { return p == seen_x.front(); }));
    CHECK(x.data() == seen_x.front());

    // Returning model and a hand-written step loop give the same sample.
    Mat<double> x_ret = x0;  // (H, D)
    Rng rng_b(13);
    sched.sample(
        x_ret,
        [&](const Mat<double>& xin, double t) {
          Mat<double> out;  // (H, D)
          exact(xin, t, out);
          return out;
        },
        rng_b);
    Mat<double> x_step = x0, pred;  // (H, D)
    Rng rng_c(13);
    const std::vector<double>& ts = sched.timesteps();
    for (std::size_t i = 0; i + 1 < ts.size(); ++i) {
      exact(x_step, ts[i], pred);
      sched.step(x_step, pred, ts[i], ts[i + 1], rng_c);
    }
    INFO(lvla::scheduler_kind_name(kind));
    CHECK((x - x_ret).cwiseAbs().maxCoeff() == 0.0);
    CHECK((x - x_step).cwiseAbs().maxCoeff() == 0.0);
    CHECK((x - x0).cwiseAbs().maxCoeff() > 0.1);
  }
}

TEST_CASE("float and double schedulers agree", "[diffusion]") {
  const GaussianTarget target{{0.5, -1.0}, {0.3, 2.0}};
  for (SchedulerKind kind :
       {SchedulerKind::FlowMatching, SchedulerKind::DDPM, SchedulerKind::DDIM}) {
    const SchedulerConfig c = ddpm_config(kind, 100, 10, BetaSchedule::Cosine);
    const NoiseScheduler<double> sd(c);
    const NoiseScheduler<float> sf(c);
    Rng init(17);
    Mat<double> xd(16, 2);  // (H, D)
    init.fill_normal(xd);
    Mat<float> xf = xd.cast<float>();  // (H, D)
    Rng rd(19), rf(19);
    sd.sample(
        xd,
        [&](const Mat<double>& x, double t, Mat<double>& out) {
          if (kind == SchedulerKind::FlowMatching)
            exact_flow_velocity(target, x, t, out);
          else
            exact_gaussian_eps(target, alpha_bar_at(sd, t), x, out);
        },
        rd);
    sf.sample(
        xf,
        [&](const Mat<float>& x, double t, Mat<float>& out) {
          if (kind == SchedulerKind::FlowMatching)
            exact_flow_velocity(target, x, t, out);
          else
            exact_gaussian_eps(target, alpha_bar_at(sd, t), x, out);
        },
        rf);
    const double diff = (xd - xf.cast<double>()).cwiseAbs().maxCoeff();
    INFO(lvla::scheduler_kind_name(kind) << ": max |double - float| = " << diff);
    // Float round-off (6e-8) amplified by 1 / sqrt(alpha_bar_T) ~ 2e3 in the first cosine step.
    CHECK(diff < 1e-3);
  }
}

TEST_CASE("scheduler kinds and schedules parse from their config names", "[diffusion]") {
  for (SchedulerKind k : {SchedulerKind::FlowMatching, SchedulerKind::DDPM, SchedulerKind::DDIM})
    CHECK(lvla::scheduler_kind_from_name(lvla::scheduler_kind_name(k)) == k);
  CHECK(lvla::scheduler_kind_from_name("flow") == SchedulerKind::FlowMatching);
  for (BetaSchedule b : {BetaSchedule::Linear, BetaSchedule::Cosine})
    CHECK(lvla::beta_schedule_from_name(lvla::beta_schedule_name(b)) == b);
}

// ---- invalid input ------------------------------------------------------------------------

TEST_CASE("invalid scheduler configs throw lvla::Error naming the field",
          "[diffusion][bad-input]") {
  const auto throws_with = [](SchedulerConfig c, const char* field) {
    INFO("field " << field);
    CHECK_THROWS_AS(NoiseScheduler<double>(c), lvla::Error);
    CHECK_THROWS_WITH(NoiseScheduler<double>(c), Contains(field));
  };
  SchedulerConfig flow;
  flow.inference_steps = 0;
  throws_with(flow, "inference_steps");
  flow = SchedulerConfig();
  flow.time_beta_a = 0.0;
  throws_with(flow, "time_beta_a");
  flow = SchedulerConfig();
  flow.time_beta_b = -1.0;
  throws_with(flow, "time_beta_b");
  flow = SchedulerConfig();
  flow.time_min = 1.0;
  throws_with(flow, "time_min");

  const SchedulerConfig base = ddpm_config(SchedulerKind::DDPM, 100, 10, BetaSchedule::Linear);
  SchedulerConfig c = base;
  c.train_steps = 0;
  throws_with(c, "train_steps");
  c = base;
  c.inference_steps = 0;
  throws_with(c, "inference_steps");
  c = base;
  c.inference_steps = 101;
  throws_with(c, "inference_steps");
  c = base;
  c.beta_start = 0.0;
  throws_with(c, "beta_start");
  c = base;
  c.beta_start = 1.0;
  throws_with(c, "beta_start");
  c = base;
  c.beta_end = 0.5 * c.beta_start;
  throws_with(c, "beta_end");
  c = base;
  c.beta_end = 1.0;
  throws_with(c, "beta_end");
  c = base;
  c.beta_schedule = BetaSchedule::Cosine;
  c.cosine_offset = 0.0;
  throws_with(c, "cosine_offset");
  c = base;
  c.beta_schedule = BetaSchedule::Cosine;
  c.max_beta = 1.0;
  throws_with(c, "max_beta");
  c = base;
  c.kind = SchedulerKind::DDIM;
  c.ddim_eta = 1.5;
  throws_with(c, "ddim_eta");
  c.ddim_eta = -0.1;
  throws_with(c, "ddim_eta");
  c = base;
  c.clip_denoised = -1.0;
  throws_with(c, "clip_denoised");

  CHECK_THROWS_AS(lvla::flow_timesteps(0), lvla::Error);
  CHECK_THROWS_AS(lvla::ddpm_timesteps(10, 0), lvla::Error);
  CHECK_THROWS_AS(lvla::ddpm_timesteps(10, 11), lvla::Error);
  CHECK_THROWS_AS(lvla::ddpm_schedule_linear(0, 1e-4, 0.02), lvla::Error);
  CHECK_THROWS_AS(lvla::ddpm_schedule_linear(10, 0.02, 1e-4), lvla::Error);
  CHECK_THROWS_AS(lvla::ddpm_schedule_cosine(10, -0.008), lvla::Error);
  // sum(beta) of ~1500 makes alpha_bar_T underflow to 0; the sampler would divide by it
  CHECK_THROWS_WITH(lvla::ddpm_schedule_linear(5000, 0.2, 0.4), Catch::Contains("underflows"));
  CHECK(lvla::ddpm_schedule_linear(1000, 1e-4, 0.02).alpha_bars.back() > 0.0);
  CHECK_THROWS_AS(lvla::ddpm_schedule_cosine(10, 0.008, 0.0), lvla::Error);
  CHECK_THROWS_AS(lvla::scheduler_kind_from_name("diffusion"), lvla::Error);
  CHECK_THROWS_AS(lvla::beta_schedule_from_name("quadratic"), lvla::Error);
  Rng rng(1);
  CHECK_THROWS_AS(lvla::flow_sample_time(rng, 1.5, 1.0, -0.1), lvla::Error);
}

TEST_CASE("mismatched shapes and invalid times throw lvla::Error", "[diffusion][bad-input]") {
  const NoiseScheduler<double> flow;
  const NoiseScheduler<double> ddpm(
      ddpm_config(SchedulerKind::DDPM, 100, 10, BetaSchedule::Cosine));
  const Mat<double> y = Mat<double>::Zero(4, 2), eps = Mat<double>::Zero(4, 3);  // mismatched
  const Mat<double> ok = Mat<double>::Zero(4, 2);
  Mat<double> out;
  Rng rng(1);
  for (const NoiseScheduler<double>* s : {&flow, &ddpm}) {
    CHECK_THROWS_WITH(s->add_noise(y, eps, 0.5, out), Contains("eps") && Contains("(4, 3)"));
    CHECK_THROWS_AS(s->target(y, eps, 0.5, out), lvla::Error);
    CHECK_THROWS_AS(s->add_noise(y, ok, 1.5, out), lvla::Error);
    CHECK_THROWS_AS(s->add_noise(y, ok, -0.1, out), lvla::Error);
    // Batched: 4 rows cannot hold 3 samples; no times at all.
    CHECK_THROWS_WITH(s->add_noise(y, ok, std::vector<double>{0.5, 0.5, 0.5}, out),
                      Contains("multiple"));
    CHECK_THROWS_AS(s->target(y, ok, std::vector<double>{}, out), lvla::Error);
    CHECK_THROWS_AS(s->add_noise(y, ok, std::vector<double>{0.5, 2.0}, out), lvla::Error);
    // Stepping: wrong prediction shape, time running backwards.
    Mat<double> x = ok;
    CHECK_THROWS_AS(s->step(x, eps, 0.5, 0.4, rng), lvla::Error);
    CHECK_THROWS_WITH(s->step(x, ok, 0.4, 0.5, rng), Contains("t_next"));
    // A model returning the wrong shape.
    CHECK_THROWS_WITH(s->sample(
                          x, [](const Mat<double>&, double) { return Mat<double>(4, 3); }, rng),
                      Contains("prediction"));
  }
  // DDPM time values must be k / T.
  CHECK_THROWS_WITH(ddpm.add_noise(y, ok, 0.375, out), Contains("k / T"));
  Mat<double> x = ok;
  CHECK_THROWS_AS(ddpm.step(x, ok, 0.375, 0.2, rng), lvla::Error);
  CHECK_THROWS_AS(ddpm.step(x, ok, 0.0, -0.01, rng), lvla::Error);
  CHECK_THROWS_AS(lvla::ddpm_step_index(0.5, 0), lvla::Error);
  CHECK_THROWS_AS(lvla::ddpm_time_value(11, 10), lvla::Error);
  // Free functions validate too.
  const lvla::DdpmSchedule sch = lvla::ddpm_schedule_cosine(10);
  CHECK_THROWS_AS(lvla::ddpm_step<double>(sch, x, ok, 5, 5, rng), lvla::Error);
  CHECK_THROWS_AS(lvla::ddpm_step<double>(sch, x, ok, 11, 0, rng), lvla::Error);
  CHECK_THROWS_AS(lvla::ddim_step<double>(sch, x, ok, 5, 0, 2.0, rng), lvla::Error);
  CHECK_THROWS_AS(lvla::ddpm_add_noise<double>(sch, y, eps, 3, out), lvla::Error);
  CHECK_THROWS_AS(lvla::ddpm_add_noise<double>(sch, y, ok, 11, out), lvla::Error);
  CHECK_THROWS_AS(lvla::flow_euler_step<double>(x, eps, 0.5, 0.4), lvla::Error);
  CHECK_THROWS_AS(lvla::flow_add_noise<double>(y, eps, 0.5, out), lvla::Error);
}
