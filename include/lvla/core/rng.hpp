// lvla::Rng: the library's seeded random number generator.
//
// Every random draw in lvla (initialisation, diffusion time and noise, replay selection, task
// randomisation) goes through this class. The generator (xoshiro256** seeded by splitmix64) and
// all distributions (uniform, normal, gamma, beta, categorical, integers, shuffles) are
// implemented here rather than taken from <random>, whose distributions differ between standard
// libraries; the same seed gives the same stream of bits everywhere. Floating-point draws go
// through std::log / std::sqrt / std::cos, which IEEE-754 and glibc make reproducible on one
// platform; across libms the last bit of a normal draw may differ.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "lvla/core/error.hpp"

namespace lvla {

class Rng {
 public:
  /// \brief Seeds the four state words from `seed` with splitmix64 (any seed is valid).
  explicit Rng(std::uint64_t seed = 0) { reseed(seed); }

  void reseed(std::uint64_t seed) {
    std::uint64_t x = seed;
    for (auto& s : state_) s = splitmix64(x);
    has_spare_ = false;
  }

  /// \brief Next 64 random bits.
  std::uint64_t next_u64() {
    const std::uint64_t result = rotl(state_[1] * 5, 7) * 9;
    const std::uint64_t t = state_[1] << 17;
    state_[2] ^= state_[0];
    state_[3] ^= state_[1];
    state_[1] ^= state_[2];
    state_[0] ^= state_[3];
    state_[2] ^= t;
    state_[3] = rotl(state_[3], 45);
    return result;
  }

  /// \brief An independent generator for stream `stream` (e.g. one per worker or per task),
  /// derived from this generator's current state without advancing it.
  Rng fork(std::uint64_t stream) const {
    std::uint64_t x = state_[0] ^ rotl(state_[1], 13) ^ rotl(state_[2], 29) ^ rotl(state_[3], 43);
    x ^= 0x9E3779B97F4A7C15ull * (stream + 1);
    return Rng(splitmix64(x));
  }

  /// \brief Uniform double in [0, 1) with 53 random bits.
  double uniform() { return static_cast<double>(next_u64() >> 11) * 0x1.0p-53; }

  /// \brief Uniform double in [lo, hi).
  double uniform(double lo, double hi) {
    LVLA_CHECK(lo <= hi, "Rng::uniform: lo (", lo, ") must be <= hi (", hi, ")");
    return lo + (hi - lo) * uniform();
  }

  /// \brief Uniform integer in [0, n), unbiased (Lemire's multiply-and-reject).
  std::uint64_t uniform_int(std::uint64_t n) {
    LVLA_CHECK(n > 0, "Rng::uniform_int: n must be > 0");
    unsigned __int128 m = static_cast<unsigned __int128>(next_u64()) * n;
    std::uint64_t low = static_cast<std::uint64_t>(m);
    if (low < n) {
      const std::uint64_t threshold = (0 - n) % n;
      while (low < threshold) {
        m = static_cast<unsigned __int128>(next_u64()) * n;
        low = static_cast<std::uint64_t>(m);
      }
    }
    return static_cast<std::uint64_t>(m >> 64);
  }

  /// \brief Standard normal draw (Box-Muller; the second value of each pair is kept for the
  /// next call).
  double normal() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    double u1 = uniform();
    while (u1 <= 0.0) u1 = uniform();
    const double u2 = uniform();
    const double radius = std::sqrt(-2.0 * std::log(u1));
    const double angle = 6.283185307179586476925 * u2;
    spare_ = radius * std::sin(angle);
    has_spare_ = true;
    return radius * std::cos(angle);
  }

  /// \brief Normal draw with mean `mean` and standard deviation `stddev` (>= 0).
  double normal(double mean, double stddev) {
    LVLA_CHECK(stddev >= 0.0, "Rng::normal: stddev must be >= 0, got ", stddev);
    return mean + stddev * normal();
  }

  /// \brief Gamma(shape, 1) draw (Marsaglia and Tsang 2000; shape < 1 by the u^(1/shape) boost).
  double gamma(double shape) {
    LVLA_CHECK(shape > 0.0, "Rng::gamma: shape must be > 0, got ", shape);
    if (shape < 1.0) {
      double u = uniform();
      while (u <= 0.0) u = uniform();
      return gamma(shape + 1.0) * std::pow(u, 1.0 / shape);
    }
    const double d = shape - 1.0 / 3.0;
    const double c = 1.0 / std::sqrt(9.0 * d);
    for (;;) {
      double x, v;
      do {
        x = normal();
        v = 1.0 + c * x;
      } while (v <= 0.0);
      v = v * v * v;
      const double u = uniform();
      if (u < 1.0 - 0.0331 * x * x * x * x) return d * v;
      if (u > 0.0 && std::log(u) < 0.5 * x * x + d * (1.0 - v + std::log(v))) return d * v;
    }
  }

  /// \brief Beta(a, b) draw as X / (X + Y) with X ~ Gamma(a), Y ~ Gamma(b). With a shape below
  /// 1 the draws are combined in log space, so shapes as small as 1e-3 (whose Gamma draws
  /// underflow to 0) still give a value in [0, 1] rather than 0 / 0.
  double beta(double a, double b) {
    LVLA_CHECK(a > 0.0 && b > 0.0 && std::isfinite(a) && std::isfinite(b),
               "Rng::beta: a and b must be finite and > 0, got a=", a, " b=", b);
    if (a >= 1.0 && b >= 1.0) {
      const double x = gamma(a);
      const double y = gamma(b);
      return x / (x + y);
    }
    const double lx = log_gamma_draw(a);
    const double ly = log_gamma_draw(b);
    return 1.0 / (1.0 + std::exp(ly - lx));  // X / (X + Y); exp overflows to inf -> 0, fine
  }

  /// \brief Index drawn with probability proportional to `weights[i]` (non-negative, not all 0).
  template <class Weights>
  std::size_t categorical(const Weights& weights) {
    double total = 0.0;
    for (std::size_t i = 0; i < static_cast<std::size_t>(weights.size()); ++i) {
      const double w = static_cast<double>(weights[i]);
      LVLA_CHECK(w >= 0.0 && std::isfinite(w), "Rng::categorical: weight ", i,
                 " must be finite and >= 0, got ", w);
      total += w;
    }
    LVLA_CHECK(total > 0.0, "Rng::categorical: weights must not all be zero");
    const double target = uniform() * total;
    double acc = 0.0;
    const std::size_t n = static_cast<std::size_t>(weights.size());
    for (std::size_t i = 0; i < n; ++i) {
      acc += static_cast<double>(weights[i]);
      if (target < acc) return i;
    }
    for (std::size_t i = n; i-- > 0;)
      if (static_cast<double>(weights[i]) > 0.0) return i;
    return n - 1;
  }

  /// \brief Fisher-Yates shuffle of any random-access container.
  template <class Container>
  void shuffle(Container& c) {
    for (std::size_t i = c.size(); i > 1; --i) {
      const std::size_t j = static_cast<std::size_t>(uniform_int(i));
      using std::swap;
      swap(c[i - 1], c[j]);
    }
  }

  /// \brief A random permutation of 0 .. n-1.
  std::vector<std::size_t> permutation(std::size_t n) {
    std::vector<std::size_t> p(n);
    for (std::size_t i = 0; i < n; ++i) p[i] = i;
    shuffle(p);
    return p;
  }

  /// \brief Fills an Eigen object with i.i.d. normal(0, stddev) draws, row by row.
  template <class Derived>
  void fill_normal(Eigen::DenseBase<Derived>& m, double stddev = 1.0) {
    for (Eigen::Index i = 0; i < m.rows(); ++i)
      for (Eigen::Index j = 0; j < m.cols(); ++j)
        m(i, j) = static_cast<typename Derived::Scalar>(stddev * normal());
  }
  /// \brief Fills an Eigen object with i.i.d. uniform(lo, hi) draws, row by row.
  template <class Derived>
  void fill_uniform(Eigen::DenseBase<Derived>& m, double lo, double hi) {
    for (Eigen::Index i = 0; i < m.rows(); ++i)
      for (Eigen::Index j = 0; j < m.cols(); ++j)
        m(i, j) = static_cast<typename Derived::Scalar>(uniform(lo, hi));
  }
  template <class Derived>
  void fill_normal(Eigen::DenseBase<Derived>&& m, double stddev = 1.0) { fill_normal(m, stddev); }
  template <class Derived>
  void fill_uniform(Eigen::DenseBase<Derived>&& m, double lo, double hi) { fill_uniform(m, lo, hi); }

  /// The full generator state (for checkpoints that resume a stream bit-identically).
  struct State {
    std::uint64_t s[4];
    double spare;
    bool has_spare;
  };
  State state() const { return State{{state_[0], state_[1], state_[2], state_[3]}, spare_, has_spare_}; }
  void set_state(const State& st) {
    for (int i = 0; i < 4; ++i) state_[i] = st.s[i];
    spare_ = st.spare;
    has_spare_ = st.has_spare;
  }

 private:
  // log of a Gamma(shape, 1) draw, consuming the same numbers as gamma(shape); for shape < 1
  // it keeps log(u) / shape instead of u^(1/shape), which underflows for small shapes
  double log_gamma_draw(double shape) {
    if (shape >= 1.0) return std::log(gamma(shape));
    double u = uniform();
    while (u <= 0.0) u = uniform();
    return log_gamma_draw(shape + 1.0) + std::log(u) / shape;
  }

  static std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  static std::uint64_t splitmix64(std::uint64_t& x) {
    std::uint64_t z = (x += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }

  std::uint64_t state_[4];
  double spare_ = 0.0;
  bool has_spare_ = false;
};

}  // namespace lvla
