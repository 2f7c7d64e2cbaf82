// Umbrella header of lvla's core module: tensors, errors, the seeded RNG, the parameter store,
// zero-allocation GEMM and safetensors I/O.
#pragma once

#include "lvla/core/atomic_file.hpp"
#include "lvla/core/error.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/core/gemm.hpp"
#include "lvla/core/param_store.hpp"
#include "lvla/core/safetensors.hpp"
#include "lvla/core/tensor.hpp"
