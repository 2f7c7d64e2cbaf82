// The scenes the tasks are set in. `Single`: every task on the one tabletop of xarm7_mjcf.hpp,
// with every object and every piece of furniture (the suite's original form). `Multi`: as
// LIBERO-10 draws its tasks from several rooms, each task belongs to one of four visually
// distinct scenes (a kitchen, a study, a living room and a hallway) that differ in the table's
// colour, the wall and floor behind it, the furniture on the table (cabinet with drawer, button
// with lamp, door) and the objects on it; the robot, the cameras, the table's size and every
// position stay as they are, and the pretraining tasks come from the same four scenes (as
// LIBERO-90 serves LIBERO-10).
//
// A scene is applied to the compiled tabletop model: the table, wall and floor take the scene's
// colours, and what the scene does not hold is taken out of sight and out of reach (its geoms
// invisible and without contacts; a free object is also held where it is by a stiff damping of
// its joint). Episode layouts are drawn exactly as in the single scene, so a seed puts every
// object a task uses where the single scene puts it.
#pragma once

#include <array>
#include <string>
#include <vector>

#include <mujoco/mujoco.h>

#include "lvla/core/enum_names.hpp"
#include "lvla/core/error.hpp"
#include "lvla/sim/model.hpp"
#include "lvla/sim/scene.hpp"
#include "lvla/sim/tasks.hpp"
#include "lvla/sim/xarm7_mjcf.hpp"

namespace lvla {
namespace sim {

/// \brief Which scenes the tasks are set in (see the file comment).
enum class SceneSet { Single, Multi };

inline constexpr EnumName<SceneSet> kSceneSetNames[] = {{SceneSet::Single, "single"}, {SceneSet::Multi, "multi"}};

inline const char* scene_set_name(SceneSet s) { return enum_name(kSceneSetNames, s, "scene set"); }

/// \throws lvla::Error for anything but "single" and "multi".
inline SceneSet scene_set_from_name(const std::string& name) { return enum_from_name(kSceneSetNames, name, "scene set"); }

/// \brief One scene of the multi-scene suite.
struct SceneStyle {
  std::string name;                 ///< "kitchen", "study", "living_room", "hallway"
  std::array<float, 4> table{};     ///< the table top's colour (RGBA)
  std::array<float, 4> wall{};      ///< the wall behind the robot
  std::array<float, 4> floor{};     ///< the floor around the table
  bool cabinet = false;             ///< the cabinet with its drawer
  bool button = false;              ///< the button with its lamp
  bool door = false;                ///< the hinged door
  std::array<bool, kNumObjects> objects{};  ///< which free objects are on the table (by Object)
  std::vector<std::string> tasks;   ///< the tasks set in it, lifelong and pretraining
};

/// \brief The four scenes of the multi-scene suite; every task is set in exactly one of them.
inline const std::vector<SceneStyle>& multi_scene_styles() {
  static const std::vector<SceneStyle> styles = [] {
    std::vector<SceneStyle> v;
    auto make = [](const char* name, std::array<float, 4> table, std::array<float, 4> wall, std::array<float, 4> floor) {
      SceneStyle st;
      st.name = name;
      st.table = table;
      st.wall = wall;
      st.floor = floor;
      return st;
    };
    SceneStyle kitchen = make("kitchen", {0.90f, 0.89f, 0.86f, 1}, {0.60f, 0.70f, 0.58f, 1}, {0.62f, 0.38f, 0.28f, 1});
    kitchen.objects = {true, true, true, true, true};  // red, green, blue cubes, plate, basket
    kitchen.tasks = {"put_red_cube_in_basket", "stack_green_on_red", "put_blue_cube_on_plate",
                     "put_blue_cube_in_basket", "stack_red_on_blue", "put_green_cube_on_plate"};
    SceneStyle study = make("study", {0.38f, 0.25f, 0.16f, 1}, {0.18f, 0.32f, 0.26f, 1}, {0.40f, 0.40f, 0.42f, 1});
    study.cabinet = true;
    study.objects = {true, true, true, false, false};
    study.tasks = {"open_drawer", "close_drawer", "put_red_cube_in_drawer_and_close", "put_green_cube_in_drawer",
                   "open_drawer_and_put_blue_cube_in"};
    SceneStyle living = make("living_room", {0.52f, 0.53f, 0.56f, 1}, {0.86f, 0.78f, 0.62f, 1}, {0.72f, 0.58f, 0.40f, 1});
    living.button = true;
    living.objects = {true, true, false, false, true};
    living.tasks = {"press_button", "press_button_and_put_green_cube_in_basket", "push_red_cube_to_right",
                    "pick_up_red_cube"};
    SceneStyle hallway = make("hallway", {0.66f, 0.72f, 0.80f, 1}, {0.30f, 0.40f, 0.58f, 1}, {0.22f, 0.22f, 0.24f, 1});
    hallway.door = true;
    hallway.objects = {false, false, true, true, false};
    hallway.tasks = {"push_plate_to_front", "open_door", "close_door", "push_plate_to_left", "pick_up_blue_cube"};
    v = {kitchen, study, living, hallway};
    return v;
  }();
  return styles;
}

/// \brief The multi-scene suite's scene of the task called `task`.
/// \throws lvla::Error when no scene holds it.
inline const SceneStyle& multi_scene_of(const std::string& task) {
  for (const SceneStyle& s : multi_scene_styles())
    for (const std::string& t : s.tasks)
      if (t == task) return s;
  throw Error("multi_scene_of: task '" + task + "' is in none of the multi-scene suite's scenes");
}

/// \brief The tabletop MJCF with a wall behind the robot and a floor under the table (named
/// "backdrop" and "floor"; visual only), which the multi-scene suite colours per scene.
inline std::string multi_scene_mjcf() {
  std::string xml = xarm7_tabletop_mjcf();
  const std::string anchor = "  </worldbody>";
  const std::size_t at = xml.find(anchor);
  LVLA_CHECK(at != std::string::npos, "multi_scene_mjcf: the tabletop MJCF has no </worldbody>");
  xml.insert(at,
             "    <geom name=\"backdrop\" type=\"box\" pos=\"-0.45 0 0.35\" size=\"0.01 2.5 1.1\" contype=\"0\" "
             "conaffinity=\"0\" rgba=\"0.5 0.5 0.5 1\"/>\n"
             "    <geom name=\"floor\" type=\"box\" pos=\"0.8 0 -0.76\" size=\"1.25 2.5 0.01\" contype=\"0\" "
             "conaffinity=\"0\" rgba=\"0.5 0.5 0.5 1\"/>\n");
  return xml;
}

namespace detail {

// Takes every geom of the bodies in the subtree of `root` out of sight and out of reach.
inline void remove_subtree(mjModel* m, int root) {
  for (int g = 0; g < m->ngeom; ++g) {
    int b = m->geom_bodyid[g];
    while (b > 0 && b != root) b = m->body_parentid[b];
    if (b != root) continue;
    m->geom_rgba[4 * g + 3] = 0.0f;
    m->geom_contype[g] = 0;
    m->geom_conaffinity[g] = 0;
  }
}

inline void set_rgba(mjModel* m, const char* geom, const std::array<float, 4>& rgba) {
  const int g = require_id(m, mjOBJ_GEOM, geom);
  for (int k = 0; k < 4; ++k) m->geom_rgba[4 * g + k] = rgba[static_cast<std::size_t>(k)];
}

}  // namespace detail

/// \brief Applies `style` to a model compiled from multi_scene_mjcf() (see the file comment).
/// \throws lvla::Error naming the first missing element when `m` is not that model.
inline void apply_scene_style(mjModel* m, const SceneStyle& style) {
  LVLA_CHECK(m != nullptr, "apply_scene_style: model is null");
  detail::set_rgba(m, "table", style.table);
  detail::set_rgba(m, "backdrop", style.wall);
  detail::set_rgba(m, "floor", style.floor);
  if (!style.cabinet) detail::remove_subtree(m, require_id(m, mjOBJ_BODY, "cabinet"));
  if (!style.button) detail::remove_subtree(m, require_id(m, mjOBJ_BODY, "button_base"));
  if (!style.door) detail::remove_subtree(m, require_id(m, mjOBJ_BODY, "door_frame"));
  for (int o = 0; o < kNumObjects; ++o) {
    if (style.objects[static_cast<std::size_t>(o)]) continue;
    const std::string name = object_name(static_cast<Object>(o));
    detail::remove_subtree(m, require_id(m, mjOBJ_BODY, name.c_str()));
    // without contacts it would fall: a stiff damping holds it (Euler integrates damping implicitly)
    const int j = require_id(m, mjOBJ_JOINT, (name + "_free").c_str());
    for (int k = 0; k < 6; ++k) m->dof_damping[m->jnt_dofadr[j] + k] = 1e6;
  }
}

/// \brief The compiled model of `task` in `scenes`: the tabletop itself (Single), or the
/// multi-scene tabletop with the task's scene applied (Multi).
/// \throws lvla::Error when the task has no scene in the multi-scene suite.
inline ModelPtr load_task_model(const Task& task, SceneSet scenes) {
  if (scenes == SceneSet::Single) return load_xarm7_tabletop();
  const SceneStyle& style = multi_scene_of(task.name);
  ModelPtr m = load_model_from_string(multi_scene_mjcf());
  apply_scene_style(m.get(), style);
  return m;
}

}  // namespace sim
}  // namespace lvla
