// Owning handles for MuJoCo models and data, and loading MJCF text from memory.
//
// The scene is compiled from a string through MuJoCo's virtual file system, so nothing is read
// from disk at run time. A model that fails to compile raises lvla::Error carrying MuJoCo's own
// message. This header knows nothing about tasks or control; see env.hpp.
#pragma once

#include <cstring>
#include <memory>
#include <mutex>
#include <string>

#include <mujoco/mujoco.h>

#include "lvla/core/error.hpp"
#include "lvla/sim/xarm7_mjcf.hpp"

namespace lvla {
namespace sim {

namespace detail {
struct ModelDeleter {
  void operator()(mjModel* m) const { mj_deleteModel(m); }
};
struct DataDeleter {
  void operator()(mjData* d) const { mj_deleteData(d); }
};
}  // namespace detail

/// Owning pointer to a compiled MuJoCo model.
using ModelPtr = std::unique_ptr<mjModel, detail::ModelDeleter>;
/// Owning pointer to a MuJoCo data block (state, derived quantities, contacts).
using DataPtr = std::unique_ptr<mjData, detail::DataDeleter>;

/// \brief Compiles MJCF text held in memory (no file access) and returns the model.
/// \param xml   the MJCF document; must not be empty
/// Compilation is serialised by a process-wide mutex (MuJoCo's XML compiler is not documented as
/// re-entrant); the compiled models and their data are independent, so environments built on
/// different threads step and render concurrently.
/// \throws lvla::Error with MuJoCo's compiler message when the model does not compile.
inline ModelPtr load_model_from_string(const std::string& xml) {
  LVLA_CHECK(!xml.empty(), "load_model_from_string: the MJCF text is empty");
  // mjVFS is large (a few hundred KB of file slots); keep it off the stack.
  auto vfs = std::make_unique<mjVFS>();
  mj_defaultVFS(vfs.get());
  const char* name = "lvla_scene.xml";
  const int rc = mj_makeEmptyFileVFS(vfs.get(), name, static_cast<int>(xml.size()));
  LVLA_CHECK(rc == 0, "load_model_from_string: could not create the in-memory file (code ", rc, ")");
  const int idx = mj_findFileVFS(vfs.get(), name);
  LVLA_CHECK(idx >= 0, "load_model_from_string: in-memory file not found after creation");
  std::memcpy(vfs->filedata[idx], xml.data(), xml.size());
  char error[1024] = {0};
  static std::mutex compile_mutex;
  mjModel* m = nullptr;
  {
    const std::lock_guard<std::mutex> lock(compile_mutex);
    m = mj_loadXML(name, vfs.get(), error, sizeof(error));
  }
  mj_deleteVFS(vfs.get());
  if (!m) throw Error(std::string("MJCF failed to compile: ") + (error[0] ? error : "unknown error"));
  return ModelPtr(m);
}

/// \brief Compiles the bundled xArm7 tabletop scene (xarm7_mjcf.hpp).
inline ModelPtr load_xarm7_tabletop() { return load_model_from_string(xarm7_tabletop_mjcf()); }

/// \brief Allocates a data block for `m` (initialised to the model's reference pose).
inline DataPtr make_data(const mjModel* m) {
  LVLA_CHECK(m != nullptr, "make_data: model is null");
  mjData* d = mj_makeData(m);
  LVLA_CHECK(d != nullptr, "make_data: MuJoCo could not allocate mjData");
  return DataPtr(d);
}

/// \brief Id of the named object of type `type` (mjOBJ_BODY, mjOBJ_GEOM, ...).
/// \throws lvla::Error naming the object when the model has no such name.
inline int require_id(const mjModel* m, mjtObj type, const char* name) {
  const int id = mj_name2id(m, type, name);
  LVLA_CHECK(id >= 0, "sim model: no ", mju_type2Str(type), " named '", name, "'");
  return id;
}

}  // namespace sim
}  // namespace lvla
