// Temporal ensembling of action chunks: query the policy at every control step and execute a
// weighted mean of what every still-valid chunk predicts for this step (Zhao et al. 2023, ACT,
// section 4 "temporal ensembling"), instead of executing `replan` actions of one chunk open-loop.
//
// A chunk predicted `age` control steps ago contributes its row `age` (its prediction for the
// current step) with weight exp(-m * age), normalised over the contributing chunks. m = 0 is the
// plain mean; larger m trusts the newest chunks more (m -> infinity executes row 0 of the newest
// chunk: replanning every step). ACT weighs the oldest chunk highest (w_i = exp(-m i), w_0 the
// oldest); that order is m < 0 here, so m is signed and both are available. On the bundled tasks
// neither lifted the paper-preset Joint policies (docs/experiments/temporal-ensembling.md).
//
// Averaging only smooths the executed trajectory: the flow-matching samples of one policy at
// temperature 1 are noisy, and their mean over overlapping chunks cancels part of that noise while
// each step still follows the latest observation.
#pragma once

#include <cmath>
#include <deque>

#include "lvla/core/error.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

template <typename S>
class TemporalEnsemble {
 public:
  /// \param m  decay of the weight with a chunk's age, exp(-m * age); finite, |m| <= 50.
  explicit TemporalEnsemble(double m) : m_(m) {
    LVLA_CHECK(std::isfinite(m) && std::abs(m) <= 50.0, "TemporalEnsemble: the decay m must be finite and in [-50, 50], got ", m);
  }

  /// \brief Forgets every chunk (call at the start of an episode).
  void reset() {
    chunks_.clear();
    step_ = 0;
  }

  /// \brief Stores a chunk (H, A) predicted at the current step. Every chunk of one episode must
  /// have the same shape; at most one chunk per step.
  void add(const Mat<S>& chunk) {
    LVLA_CHECK(chunk.rows() > 0 && chunk.cols() > 0, "TemporalEnsemble::add: empty chunk");
    if (!chunks_.empty())
      LVLA_CHECK(chunk.rows() == chunks_.back().actions.rows() && chunk.cols() == chunks_.back().actions.cols(),
                 "TemporalEnsemble::add: chunk (", chunk.rows(), ", ", chunk.cols(), ") differs from the episode's (",
                 chunks_.back().actions.rows(), ", ", chunks_.back().actions.cols(), "); reset() between policies");
    LVLA_CHECK(chunks_.empty() || chunks_.back().step < step_, "TemporalEnsemble::add: a chunk was already added at step ",
               step_, "; call next() to execute it first");
    chunks_.push_back({step_, chunk});
  }

  /// \brief The action (1, A) to execute at the current step: the weighted mean over the stored
  /// chunks that still cover it. Advances to the next step; chunks that no longer cover a step
  /// are dropped. Throws when no chunk covers the step (add() one first).
  Mat<S> next() {
    while (!chunks_.empty() && step_ - chunks_.front().step >= chunks_.front().actions.rows()) chunks_.pop_front();
    LVLA_CHECK(!chunks_.empty(), "TemporalEnsemble::next: no stored chunk covers step ", step_, "; add() a chunk first");
    // weights relative to the heaviest chunk (the newest for m >= 0, the oldest for m < 0): every
    // exponent is <= 0, so exp() cannot overflow whatever the chunk length
    const long ref = step_ - (m_ >= 0 ? chunks_.back().step : chunks_.front().step);
    Mat<S> out = Mat<S>::Zero(1, chunks_.back().actions.cols());
    double wsum = 0.0;
    for (const Entry& c : chunks_) {
      const long age = step_ - c.step;
      const double w = std::exp(-m_ * static_cast<double>(age - ref));
      out += static_cast<S>(w) * c.actions.row(age);
      wsum += w;
    }
    out /= static_cast<S>(wsum);
    ++step_;
    return out;
  }

  double decay() const { return m_; }
  /// \brief Chunks currently stored.
  std::size_t size() const { return chunks_.size(); }

 private:
  struct Entry {
    long step;
    Mat<S> actions;
  };
  double m_;
  long step_ = 0;
  std::deque<Entry> chunks_;
};

}  // namespace lvla
