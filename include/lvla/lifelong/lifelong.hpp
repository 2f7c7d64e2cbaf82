// Umbrella header of lvla's lifelong module: task data, the methods and the learner that runs
// them (LifelongVLA and the paper's baselines), and the metrics of an accuracy matrix and the intervals of success rates.
#pragma once

#include "lvla/lifelong/learner.hpp"
#include "lvla/lifelong/intervals.hpp"
#include "lvla/lifelong/learner_state.hpp"
#include "lvla/lifelong/metrics.hpp"
#include "lvla/lifelong/task_data.hpp"
