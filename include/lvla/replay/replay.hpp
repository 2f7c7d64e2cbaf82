// Umbrella header of the replay module: the reservoir buffer and per-task selection of the
// cache-efficient stochastic replay (LifelongVLA eq. 8), prefix-cache and raw-sample entries,
// memory accounting (files: lvla/io/replay_io.hpp). The replay step itself (eqs. 9-10) is the learner's.
#pragma once

#include "lvla/replay/reservoir.hpp"
#include "lvla/replay/prefix_cache.hpp"
#include "lvla/replay/raw_sample.hpp"
#include "lvla/replay/memory.hpp"
