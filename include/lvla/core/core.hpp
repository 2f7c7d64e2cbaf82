// Umbrella header of lvla's core module: tensors, errors, the seeded RNG, the parameter store and
// zero-allocation GEMM. No JSON and no POSIX header: file I/O is lvla/io (io.hpp).
#pragma once

#include "lvla/core/enum_names.hpp"
#include "lvla/core/error.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/core/gemm.hpp"
#include "lvla/core/lanes.hpp"
#include "lvla/core/param_store.hpp"
#include "lvla/core/tensor.hpp"
#include "lvla/core/threads.hpp"
