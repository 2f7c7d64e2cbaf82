// Umbrella header of lvla's io module: everything that touches files or JSON. The atomic file
// writer, snapshots (directories published whole), safetensors, adapter files, replay-buffer files
// and metrics export. Depends on core only; core itself
// includes no JSON and no POSIX header.
#pragma once

#include "lvla/io/adapter_io.hpp"
#include "lvla/io/atomic_file.hpp"
#include "lvla/io/metrics_io.hpp"
#include "lvla/io/params_io.hpp"
#include "lvla/io/replay_io.hpp"
#include "lvla/io/safetensors.hpp"
#include "lvla/io/snapshot.hpp"
