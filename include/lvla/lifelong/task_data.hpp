// Training data of one task of a lifelong stream: samples of (camera images, instruction, robot
// state, action chunk). The task id is bookkeeping for metrics and memory accounting only; no
// learner passes it to the policy (task identity is unavailable at test time, paper section 3).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "lvla/core/tensor.hpp"

namespace lvla {

template <class S>
struct LifelongSample {
  std::vector<std::uint8_t> images;  ///< cameras * H * W * 3 bytes (HWC per camera)
  std::string instruction;           ///< natural-language instruction
  Vec<S> state;                      ///< (Ds) raw robot state
  Mat<S> actions;                    ///< (H, A) raw action chunk starting at this step
  /// Optional target of the learner's auxiliary loss (LearnerConfig::aux_weight), the same size
  /// in every sample of a task; the pipeline's demonstrations hold the objects' (x, y) table
  /// positions at this step. Never an input of the policy.
  Vec<S> aux;
};

template <class S>
struct TaskData {
  std::int64_t task_id = 0;  ///< position of the task in the stream (metrics only)
  std::string name;          ///< e.g. the task's registry name
  std::vector<LifelongSample<S>> samples;
};

}  // namespace lvla
