// lvla/lora: low-rank adapters on frozen linear layers. A single LoRA (lora_adapter.hpp), the
// paper's dual-timescale LoRA with its shared gate (eqs. 2-6: dual_lora.hpp, gate.hpp) and
// gradient routing (eq. 4), per-task LoRA experts with a router (experts.hpp, a baseline), the
// adapted layers a model switches by config (adapted_linear.hpp) and adapter files
// (lvla/io/adapter_io.hpp). Backbone layers themselves live in lvla/nn.
#pragma once

#include "lvla/lora/adapted_linear.hpp"
#include "lvla/lora/dual_lora.hpp"
#include "lvla/lora/experts.hpp"
#include "lvla/lora/gate.hpp"
#include "lvla/lora/lora_adapter.hpp"
#include "lvla/lora/mixture.hpp"
