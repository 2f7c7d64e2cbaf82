// Umbrella header of lvla::sim, the bundled MuJoCo xArm7 tabletop environment.
//
// Includes the embedded model, the CPU camera, the controller, the tasks with their scripted
// experts, the environment, demonstration datasets (HDF5) and rollout rendering. Link the CMake
// target lvla::sim; it depends on MuJoCo, HDF5 and stb but never on the learning code.
#pragma once

#include "lvla/sim/camera.hpp"
#include "lvla/sim/controller.hpp"
#include "lvla/sim/dataset.hpp"
#include "lvla/sim/env.hpp"
#include "lvla/sim/expert.hpp"
#include "lvla/sim/model.hpp"
#include "lvla/sim/render.hpp"
#include "lvla/sim/scene.hpp"
#include "lvla/sim/scenes.hpp"
#include "lvla/sim/tasks.hpp"
#include "lvla/sim/xarm7_mjcf.hpp"
