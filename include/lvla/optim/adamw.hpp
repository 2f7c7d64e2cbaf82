// AdamW over the parameter groups of a ParamStore, with per-group learning rate and weight decay.
//
// Implements Loshchilov & Hutter's decoupled weight decay as PyTorch's torch.optim.AdamW does:
// per element, p <- p (1 - lr wd), m <- b1 m + (1 - b1) g, v <- b2 v + (1 - b2) g^2, then
// p <- p - (lr / (1 - b1^t)) m / (sqrt(v) / sqrt(1 - b2^t) + eps), where lr is the group's rate
// times the schedule factor and t counts the updates the group has had. Frozen groups are
// skipped and get no moments. A group whose gradient is all zeros on a step has received no
// gradient (the dual LoRA's long-term pathway before the first replay rows, say) and is skipped
// the same way, as torch.optim skips a parameter whose .grad is None: no decay, no moment
// update, and its t does not advance, so its first real update has the bias correction of a
// fresh optimizer. State (moments and step counts) saves to and loads from
// safetensors so a run resumes bit-identically. It does not clip gradients (clip.hpp) and has
// no amsgrad, maximize or fused multi-tensor variants.
#pragma once

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

#include "lvla/core/threads.hpp"
#include "lvla/core/error.hpp"
#include "lvla/core/param_store.hpp"
#include "lvla/io/safetensors.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief Hyper-parameters of AdamW shared by all groups (lr and weight decay are per group,
/// in ParamGroupOptions).
struct AdamWConfig {
  double beta1 = 0.9;    ///< first-moment decay, in [0, 1)
  double beta2 = 0.999;  ///< second-moment decay, in [0, 1)
  double eps = 1e-8;     ///< added to the bias-corrected sqrt(v), > 0
};

/// \brief Throws lvla::Error unless beta1, beta2 are in [0, 1) and eps > 0 (all finite).
inline void adamw_validate(const AdamWConfig& c) {
  LVLA_CHECK(c.beta1 >= 0.0 && c.beta1 < 1.0, "AdamW: beta1 must be in [0, 1), got ", c.beta1);
  LVLA_CHECK(c.beta2 >= 0.0 && c.beta2 < 1.0, "AdamW: beta2 must be in [0, 1), got ", c.beta2);
  LVLA_CHECK(c.eps > 0.0 && std::isfinite(c.eps), "AdamW: eps must be finite and > 0, got ", c.eps);
}

namespace detail {

inline NamedTensor i64_scalar(const std::string& name, std::int64_t value) {
  NamedTensor t;
  t.name = name;
  t.dtype = Dtype::I64;
  t.bytes.resize(8);
  put_u64_le(t.bytes.data(), static_cast<std::uint64_t>(value));
  return t;
}

inline std::int64_t read_i64_scalar(const NamedTensor& t, const std::string& where) {
  LVLA_CHECK(t.dtype == Dtype::I64 && t.shape.empty() && t.bytes.size() == 8, where, ": tensor '",
             t.name, "' must be an I64 scalar (shape []), got ", dtype_name(t.dtype), " ",
             shape_str(t.shape));
  return static_cast<std::int64_t>(get_u64_le(t.bytes.data()));
}

}  // namespace detail

/// \brief AdamW bound to the group layout of one ParamStore.
///
/// Performance: one pass over each trainable group's flat buffers per step; the moments of a
/// group (two vectors of its size) are allocated at its first update.
template <class S>
class AdamW {
 public:
  /// \brief Optimizer state of one parameter group.
  struct GroupState {
    std::string name;           ///< the group's name in the store
    Index size = 0;             ///< scalars in the group
    std::int64_t step = 0;      ///< updates this group has had (t of the bias correction);
                                ///< steps with an all-zero gradient do not count
    Vec<S> exp_avg;             ///< (size) first moment m; empty until the first update
    Vec<S> exp_avg_sq;          ///< (size) second moment v; empty until the first update
  };

  /// \brief Binds to the groups of a finalized store; throws on an invalid config.
  explicit AdamW(const ParamStore<S>& store, const AdamWConfig& config = {}) : config_(config) {
    adamw_validate(config_);
    LVLA_CHECK(store.finalized(), "AdamW: the store must be finalized before the optimizer binds");
    for (const auto& g : store.groups()) {
      GroupState s;
      s.name = g.name;
      s.size = g.size();
      groups_.push_back(std::move(s));
    }
  }

  /// \brief One update of every non-frozen group of `store` from its current gradients. A group
  /// whose gradient is exactly zero everywhere is left as it is (weights, moments and step).
  /// \param lr_factor  multiplies every group's lr (a schedule's factor), finite and >= 0
  void step(ParamStore<S>& store, double lr_factor = 1.0) {
    LVLA_CHECK(std::isfinite(lr_factor) && lr_factor >= 0.0,
               "AdamW::step: lr_factor must be finite and >= 0, got ", lr_factor);
    check_layout(store);
    for (std::size_t gi = 0; gi < groups_.size(); ++gi) {
      const auto& opt = store.groups()[gi].options;
      LVLA_CHECK(std::isfinite(opt.lr) && opt.lr >= 0.0, "AdamW::step: group '", groups_[gi].name,
                 "': lr must be finite and >= 0, got ", opt.lr);
      LVLA_CHECK(std::isfinite(opt.weight_decay) && opt.weight_decay >= 0.0, "AdamW::step: group '",
                 groups_[gi].name, "': weight_decay must be finite and >= 0, got ",
                 opt.weight_decay);
    }
    for (std::size_t gi = 0; gi < groups_.size(); ++gi) {
      auto& g = store.groups()[gi];
      if (g.options.frozen || all_zero(g.grad)) continue;
      update_group(groups_[gi], g.value, g.grad, g.options.lr * lr_factor, g.options.weight_decay);
    }
    ++steps_;
  }

  /// \brief Number of step() calls since construction or reset (restored by load_state).
  std::int64_t steps() const { return steps_; }
  /// \brief The betas and eps this optimizer was built with.
  const AdamWConfig& config() const { return config_; }
  /// \brief Per-group state, in the order of the store's groups.
  const std::vector<GroupState>& group_states() const { return groups_; }

  /// \brief Forgets all moments and step counts.
  void reset() {
    steps_ = 0;
    for (GroupState& s : groups_) {
      s.step = 0;
      s.exp_avg.resize(0);
      s.exp_avg_sq.resize(0);
    }
  }

  /// \brief The state as named tensors: "adamw.step" (I64 scalar) and, for each group that has
  /// been updated, "adamw.<group>.step" (I64 scalar), "adamw.<group>.exp_avg" and
  /// "adamw.<group>.exp_avg_sq" (shape [size], dtype of S, so a reload is bit-identical).
  TensorDict state_tensors() const {
    TensorDict out;
    out.push_back(detail::i64_scalar("adamw.step", steps_));
    for (const GroupState& s : groups_) {
      if (s.step == 0) continue;
      const std::string prefix = "adamw." + s.name + ".";
      const std::vector<std::uint64_t> shape{static_cast<std::uint64_t>(s.size)};
      out.push_back(detail::i64_scalar(prefix + "step", s.step));
      out.push_back(make_tensor(prefix + "exp_avg", shape, s.exp_avg.data()));
      out.push_back(make_tensor(prefix + "exp_avg_sq", shape, s.exp_avg_sq.data()));
    }
    return out;
  }

  /// \brief The metadata save_state writes: the optimizer's name and config, for readers.
  Metadata state_metadata() const {
    return {{"lvla.optimizer", "adamw"},
            {"adamw.beta1", detail::format_double(config_.beta1)},
            {"adamw.beta2", detail::format_double(config_.beta2)},
            {"adamw.eps", detail::format_double(config_.eps)}};
  }

  /// \brief Restores the state from tensors written by state_tensors (F32 or F64 moments).
  ///
  /// Tensors whose names do not start with "adamw." are ignored, so a file can also hold the
  /// parameters. Validates everything before it changes anything: "adamw.step" present; each
  /// group's three tensors present together, step >= 1, moments of shape [group size]; no
  /// "adamw." tensor for a group this optimizer does not have. A group without tensors starts
  /// fresh. Throws lvla::Error naming the tensor.
  void load_state_tensors(const TensorDict& tensors, const std::string& source = "<memory>") {
    const std::string where = "AdamW::load_state '" + source + "'";
    const NamedTensor* total = nullptr;
    struct Found {
      const NamedTensor* step = nullptr;
      const NamedTensor* exp_avg = nullptr;
      const NamedTensor* exp_avg_sq = nullptr;
    };
    std::vector<Found> found(groups_.size());
    for (const NamedTensor& t : tensors) {
      if (t.name.compare(0, 6, "adamw.") != 0) continue;
      if (t.name == "adamw.step") {
        total = &t;
        continue;
      }
      bool matched = false;
      for (std::size_t gi = 0; gi < groups_.size() && !matched; ++gi) {
        const std::string prefix = "adamw." + groups_[gi].name + ".";
        if (t.name == prefix + "step") found[gi].step = &t, matched = true;
        else if (t.name == prefix + "exp_avg") found[gi].exp_avg = &t, matched = true;
        else if (t.name == prefix + "exp_avg_sq") found[gi].exp_avg_sq = &t, matched = true;
      }
      LVLA_CHECK(matched, where, ": tensor '", t.name,
                 "' does not belong to any parameter group of this optimizer");
    }
    LVLA_CHECK(total != nullptr, where, ": tensor 'adamw.step' is missing");
    const std::int64_t steps = detail::read_i64_scalar(*total, where);
    LVLA_CHECK(steps >= 0, where, ": tensor 'adamw.step' must be >= 0, got ", steps);

    std::vector<GroupState> next = groups_;
    for (std::size_t gi = 0; gi < groups_.size(); ++gi) {
      const Found& f = found[gi];
      GroupState& s = next[gi];
      const std::string prefix = "adamw." + s.name + ".";
      const int present = (f.step != nullptr) + (f.exp_avg != nullptr) + (f.exp_avg_sq != nullptr);
      s.step = 0;
      s.exp_avg.resize(0);
      s.exp_avg_sq.resize(0);
      if (present == 0) continue;
      LVLA_CHECK(present == 3, where, ": tensor '", prefix,
                 f.step == nullptr ? "step" : f.exp_avg == nullptr ? "exp_avg" : "exp_avg_sq",
                 "' is missing (a group's step, exp_avg and exp_avg_sq come together)");
      s.step = detail::read_i64_scalar(*f.step, where);
      LVLA_CHECK(s.step >= 1, where, ": tensor '", f.step->name, "' must be >= 1, got ", s.step);
      const std::vector<std::uint64_t> shape{static_cast<std::uint64_t>(s.size)};
      for (const NamedTensor* m : {f.exp_avg, f.exp_avg_sq}) {
        LVLA_CHECK(m->shape == shape, where, ": tensor '", m->name, "' has shape ",
                   detail::shape_str(m->shape), ", group '", s.name, "' needs ",
                   detail::shape_str(shape));
        LVLA_CHECK(m->dtype == Dtype::F32 || m->dtype == Dtype::F64, where, ": tensor '", m->name,
                   "' has dtype ", dtype_name(m->dtype), ", moments load from F32 or F64");
      }
      s.exp_avg.resize(s.size);
      s.exp_avg_sq.resize(s.size);
      detail::decode_values(f.exp_avg->bytes.data(), static_cast<std::size_t>(s.size),
                            f.exp_avg->dtype, s.exp_avg.data(), where);
      detail::decode_values(f.exp_avg_sq->bytes.data(), static_cast<std::size_t>(s.size),
                            f.exp_avg_sq->dtype, s.exp_avg_sq.data(), where);
      // a NaN or negative second moment would turn the first step's update into NaN
      LVLA_CHECK(s.exp_avg.allFinite(), where, ": tensor '", f.exp_avg->name, "' holds a non-finite value");
      LVLA_CHECK(s.exp_avg_sq.allFinite() && (s.exp_avg_sq.array() >= S(0)).all(), where, ": tensor '",
                 f.exp_avg_sq->name, "' must hold finite values >= 0 (a second moment)");
    }
    groups_ = std::move(next);
    steps_ = steps;
  }

  /// \brief Saves the state to `path` atomically (user metadata plus state_metadata()).
  void save_state(const std::string& path, const Metadata& metadata = {}) const {
    Metadata meta = metadata;
    for (const auto& kv : state_metadata()) meta[kv.first] = kv.second;
    safetensors_save(path, state_tensors(), meta);
  }

  /// \brief Loads state saved by save_state (see load_state_tensors for the checks).
  void load_state(const std::string& path) { load_state_tensors(safetensors_load(path).tensors, path); }

 private:
  void check_layout(const ParamStore<S>& store) const {
    LVLA_CHECK(store.groups().size() == groups_.size(), "AdamW::step: the store has ",
               store.groups().size(), " groups, the optimizer was built for ", groups_.size());
    for (std::size_t gi = 0; gi < groups_.size(); ++gi) {
      const auto& g = store.groups()[gi];
      LVLA_CHECK(g.name == groups_[gi].name && g.size() == groups_[gi].size &&
                     g.grad.size() == g.size(),
                 "AdamW::step: group ", gi, " is '", g.name, "' with ", g.size(),
                 " scalars, the optimizer was built for '", groups_[gi].name, "' with ",
                 groups_[gi].size);
    }
  }

  // True when every gradient element is exactly zero (stops at the first that is not, so a
  // group that receives a gradient pays for a few elements).
  static bool all_zero(const Vec<S>& grad) {
    const S* g = grad.data();
    for (Index i = 0, n = grad.size(); i < n; ++i)
      if (g[i] != S(0)) return false;
    return true;
  }

  void update_group(GroupState& s, Vec<S>& value, const Vec<S>& grad, double lr, double wd) {
    if (s.step == 0) {
      s.exp_avg = Vec<S>::Zero(s.size);
      s.exp_avg_sq = Vec<S>::Zero(s.size);
    }
    s.step += 1;
    const double t = static_cast<double>(s.step);
    const S b1 = static_cast<S>(config_.beta1), b2 = static_cast<S>(config_.beta2);
    const S one_minus_b1 = static_cast<S>(1.0 - config_.beta1);
    const S one_minus_b2 = static_cast<S>(1.0 - config_.beta2);
    const S step_size = static_cast<S>(lr / (1.0 - std::pow(config_.beta1, t)));
    const S bc2_sqrt = static_cast<S>(std::sqrt(1.0 - std::pow(config_.beta2, t)));
    const S decay = static_cast<S>(1.0 - lr * wd);
    const S eps = static_cast<S>(config_.eps);
    S* p = value.data();
    const S* g = grad.data();
    S* m = s.exp_avg.data();
    S* v = s.exp_avg_sq.data();
    const bool decayed = wd != 0.0;
    auto update = [&](Index begin, Index end) {
      for (Index i = begin; i < end; ++i) {
        if (decayed) p[i] *= decay;
        m[i] = b1 * m[i] + one_minus_b1 * g[i];
        v[i] = b2 * v[i] + one_minus_b2 * (g[i] * g[i]);
        const S denom = std::sqrt(v[i]) / bc2_sqrt + eps;
        p[i] -= step_size * (m[i] / denom);
      }
    };
    // Element-wise: split over the threads in blocks of kBlock elements, so every block starts
    // where the one-thread loop's vector iterations do and the bits do not depend on the split.
    constexpr Index kBlock = 1024;
    const Index blocks = (s.size + kBlock - 1) / kBlock;
    const int threads = loop_threads(blocks, 10.0 * static_cast<double>(s.size));
    if (threads <= 1) {
      update(0, s.size);
      return;
    }
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(static)
#endif
    for (Index k = 0; k < blocks; ++k) update(k * kBlock, std::min(s.size, (k + 1) * kBlock));
  }

  AdamWConfig config_;
  std::vector<GroupState> groups_;
  std::int64_t steps_ = 0;
};

}  // namespace lvla
