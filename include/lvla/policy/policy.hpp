// Umbrella header of lvla's policy module: the pi0-style VLA policy in miniature, its config,
// tokenizer, normalisers and the temporal ensembling of its action chunks.
#pragma once

#include "lvla/policy/augment.hpp"
#include "lvla/policy/config.hpp"
#include "lvla/policy/normalizer.hpp"
#include "lvla/policy/temporal_ensemble.hpp"
#include "lvla/policy/tokenizer.hpp"
#include "lvla/policy/vla_policy.hpp"
