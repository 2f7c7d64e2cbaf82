// The weight average within a task (LearnerConfig::ema_decay): after every step
// avg = d avg + (1 - d) theta over the groups trained in the task, starting from the weights at
// begin_task; with the warm-up (LearnerConfig::ema_warmup) the n-th update uses
// d = min(ema_decay, (1 + n) / (10 + n)).
#pragma once

#include <algorithm>
#include <vector>

#include "lvla/core/error.hpp"
#include "lvla/core/param_store.hpp"

namespace lvla {

/// \brief The decay of the `step`-th update of a task (from 1).
inline double ema_decay_at(double decay, bool warmup, int step) {
  LVLA_CHECK(step >= 1, "ema_decay_at: steps count from 1, got ", step);
  if (!warmup) return decay;
  return std::min(decay, (1.0 + step) / (10.0 + step));
}

template <class S>
class WeightAverage {
 public:
  /// \brief Starts from the current values of every unfrozen group of `store`.
  void start(const ParamStore<S>& store) {
    clear();
    for (const auto& g : store.groups()) average_.push_back(g.options.frozen ? Vec<S>() : g.value);
  }
  /// \brief avg = d avg + (1 - d) theta per averaged group.
  void update(const ParamStore<S>& store, S d) {
    const auto& groups = store.groups();
    LVLA_CHECK(average_.size() == groups.size(), "WeightAverage: the parameter groups changed during a task");
    for (std::size_t g = 0; g < groups.size(); ++g)
      if (average_[g].size()) average_[g] = d * average_[g] + (S(1) - d) * groups[g].value;
  }
  /// \brief Exchanges the stored values with the average (contents, not buffers: the layers'
  /// views point into the groups' storage); a second call exchanges them back.
  void swap(ParamStore<S>& store) {
    auto& groups = store.groups();
    LVLA_CHECK(average_.size() == groups.size(), "WeightAverage::swap: no average of these groups");
    for (std::size_t g = 0; g < groups.size(); ++g)
      if (average_[g].size())
        std::swap_ranges(average_[g].data(), average_[g].data() + average_[g].size(), groups[g].value.data());
    swapped_ = !swapped_;
  }
  bool swapped() const { return swapped_; }
  void clear() {
    average_.clear();
    swapped_ = false;
  }

 private:
  std::vector<Vec<S>> average_;  // per parameter group; empty for frozen groups
  bool swapped_ = false;
};

}  // namespace lvla
