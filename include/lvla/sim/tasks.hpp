// The task registry: instructions with paraphrases, randomised initial-state distributions,
// success predicates and scripted-expert plans, LIBERO style.
//
// Two suites share one scene and its objects: `Lifelong` (10 tasks for the continual-learning
// stream, a LIBERO-10-like mix with two-step compositions) and `Pretrain` (10 different tasks for
// the frozen backbone, as LIBERO-90 serves LIBERO-10). A task's initial state is drawn from its
// layout with an lvla::Rng, so one seed gives one episode. Predicates are in scene.hpp; the
// experts' primitives in expert.hpp.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "lvla/core/enum_names.hpp"
#include "lvla/core/error.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/sim/expert.hpp"
#include "lvla/sim/scene.hpp"

namespace lvla {
namespace sim {

/// Which stream a task belongs to.
enum class TaskSuite { Lifelong, Pretrain };

/// \brief Where an episode's free objects and articulations start.
struct LayoutSpec {
  /// Region (centre positions) per object; defaults to the shared table area.
  Region region[kNumObjects] = {
      {0.28, 0.58, -0.24, 0.17}, {0.28, 0.58, -0.24, 0.17}, {0.28, 0.58, -0.24, 0.17},
      {0.28, 0.58, -0.24, 0.17}, {0.30, 0.58, -0.22, 0.15}};
  /// Extra areas no object may overlap in this task (e.g. the path of a push).
  std::vector<Region> keep_out;
  double drawer_min = 0.0, drawer_max = 0.0;  ///< initial drawer opening range (m)
  double door_min = 0.0, door_max = 0.0;      ///< initial door angle range (rad)
  bool cube_in_basket[3] = {false, false, false};  ///< cubes that start inside the basket
  double cube_yaw = 0.5;                      ///< cube yaw drawn in [-cube_yaw, cube_yaw]
  double arm_noise = 0.03;                    ///< per-joint noise around home (rad)
};

/// \brief One language-conditioned task.
struct Task {
  std::string name;                      ///< unique id, snake_case
  TaskSuite suite = TaskSuite::Lifelong; ///< stream it belongs to
  std::string instruction;               ///< canonical instruction
  std::vector<std::string> paraphrases;  ///< at least 3 rewordings for robustness evaluation
  int max_steps = 300;                   ///< episode step limit (about 1.5x the longest expert episode)
  LayoutSpec layout;                     ///< initial-state distribution
  /// Goal predicate over the simulator state.
  std::function<bool(const Scene&, const mjData*, const TaskState&)> success;
  /// Scripted expert plan (fresh for each episode).
  std::function<Plan()> expert_plan;

  /// \brief Instruction variant: 0 is the canonical instruction, 1..n the paraphrases.
  /// \throws lvla::Error when `variant` is out of range.
  const std::string& instruction_variant(int variant) const {
    LVLA_CHECK(variant >= 0 && variant <= static_cast<int>(paraphrases.size()), "Task '", name,
               "': instruction variant must be in [0, ", paraphrases.size(), "], got ", variant);
    return variant == 0 ? instruction : paraphrases[static_cast<std::size_t>(variant - 1)];
  }
};

/// Fixed obstacles objects must not start on: cabinet + drawer sweep, button + lamp, door sweep.
inline std::vector<Region> fixed_keep_out() {
  return {{0.24, 0.70, 0.17, 0.42}, {0.19, 0.31, -0.40, -0.24}, {0.38, 0.56, -0.42, -0.215}};
}

/// Footprint radius of an object for non-overlapping placement (m).
inline double object_footprint(Object o) {
  switch (o) {
    case Object::Plate: return 0.08;
    case Object::Basket: return 0.105;
    default: return 0.045;
  }
}

namespace detail {

inline bool circle_hits_rect(double x, double y, double r, const Region& b) {
  const double cx = std::max(b.x_min, std::min(x, b.x_max));
  const double cy = std::max(b.y_min, std::min(y, b.y_max));
  return (cx - x) * (cx - x) + (cy - y) * (cy - y) < r * r;
}

inline Region region_around(double x, double y, double half) { return {x - half, x + half, y - half, y + half}; }

inline Task make_task(std::string name, TaskSuite suite, std::string instruction,
                      std::vector<std::string> paraphrases, int max_steps, LayoutSpec layout,
                      std::function<bool(const Scene&, const mjData*, const TaskState&)> success,
                      std::function<Plan()> plan) {
  Task t;
  t.name = std::move(name);
  t.suite = suite;
  t.instruction = std::move(instruction);
  t.paraphrases = std::move(paraphrases);
  t.max_steps = max_steps;
  t.layout = std::move(layout);
  t.success = std::move(success);
  t.expert_plan = std::move(plan);
  return t;
}

}  // namespace detail

/// Goal region of "push the plate to the front of the table" (toward the robot).
inline Region front_region() { return {0.24, 0.34, -0.16, 0.10}; }
/// Goal region of "push the plate to the left side of the table" (+y, robot's left).
inline Region left_region() { return {0.26, 0.38, 0.06, 0.17}; }
/// Goal region of "push the red cube to the right side of the table" (-y).
inline Region right_region() { return {0.30, 0.52, -0.24, -0.13}; }

/// \brief Every task, lifelong suite first; ids are indices into this list.
inline const std::vector<Task>& all_tasks() {
  static const std::vector<Task> tasks = [] {
    using O = Object;
    using S = Scene;
    const auto L = TaskSuite::Lifelong;
    const auto P = TaskSuite::Pretrain;
    std::vector<Task> v;
    LayoutSpec base;
    LayoutSpec drawer_open = base;
    drawer_open.drawer_min = 0.13;
    drawer_open.drawer_max = kDrawerTravel;

    // ---------------- lifelong stream (LIBERO-10-like) ----------------
    v.push_back(detail::make_task("put_red_cube_in_basket", L, "put the red cube in the basket",
        {"pick up the red cube and place it in the basket", "drop the red block into the basket",
         "move the red cube into the basket"}, 170, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.in_basket(d, O::RedCube); },
        [] { return plan_put_in_basket(O::RedCube); }));
    v.push_back(detail::make_task("stack_green_on_red", L, "stack the green cube on the red cube",
        {"put the green cube on top of the red cube", "place the green block onto the red block",
         "pick up the green cube and set it on the red one"}, 180, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.on(d, O::GreenCube, O::RedCube); },
        [] { return plan_stack(O::GreenCube, O::RedCube); }));
    v.push_back(detail::make_task("open_drawer", L, "open the drawer",
        {"pull the drawer open", "slide the drawer of the cabinet out", "open the cabinet drawer"},
        90, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.drawer_open(d); },
        [] { return plan_open_drawer(); }));
    v.push_back(detail::make_task("close_drawer", L, "close the drawer",
        {"push the drawer shut", "slide the cabinet drawer closed", "shut the open drawer"}, 100,
        [] { LayoutSpec l; l.drawer_min = 0.08; l.drawer_max = kDrawerTravel; return l; }(),
        [](const S& s, const mjData* d, const TaskState&) { return s.drawer_closed(d); },
        [] { return plan_close_drawer(); }));
    v.push_back(detail::make_task("push_plate_to_front", L, "push the plate to the front of the table",
        {"slide the plate toward the front of the table", "move the plate to the front by pushing it",
         "push the plate closer to the robot"}, 120,
        [] {
          LayoutSpec l;
          l.region[static_cast<int>(O::Plate)] = {0.44, 0.50, -0.08, 0.02};
          l.keep_out.push_back({0.20, 0.64, -0.17, 0.11});
          l.region[static_cast<int>(O::Basket)] = {0.74, 0.77, -0.12, 0.05};
          l.cube_in_basket[0] = l.cube_in_basket[1] = l.cube_in_basket[2] = true;
          return l;
        }(),
        [](const S& s, const mjData* d, const TaskState&) { return s.at(d, O::Plate, front_region()); },
        [] { return plan_push(O::Plate, 0.05, front_region(), 0.015); }));
    v.push_back(detail::make_task("press_button", L, "press the button",
        {"push the button down", "press the orange button", "turn on the lamp with the button"}, 70,
        base,
        [](const S&, const mjData*, const TaskState& ts) { return ts.lamp_on; },
        [] { return plan_press_button(); }));
    v.push_back(detail::make_task("put_blue_cube_on_plate", L, "put the blue cube on the plate",
        {"place the blue cube onto the plate", "pick up the blue block and set it on the plate",
         "move the blue cube onto the plate"}, 200, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.on(d, O::BlueCube, O::Plate, 0.05); },
        [] { return plan_put_on_plate(O::BlueCube); }));
    v.push_back(detail::make_task("put_red_cube_in_drawer_and_close", L,
        "put the red cube in the drawer and close it",
        {"place the red cube into the drawer, then shut the drawer",
         "drop the red block in the open drawer and push it closed",
         "store the red cube in the drawer and close the drawer"}, 250, drawer_open,
        [](const S& s, const mjData* d, const TaskState&) { return s.in_drawer(d, O::RedCube) && s.drawer_closed(d); },
        [] { Plan p = plan_put_in_drawer(O::RedCube); detail::append(p, plan_close_drawer()); return p; }));
    v.push_back(detail::make_task("press_button_and_put_green_cube_in_basket", L,
        "press the button and put the green cube in the basket",
        {"push the button, then place the green cube in the basket",
         "turn on the lamp and drop the green block into the basket",
         "press the orange button and move the green cube into the basket"}, 270, base,
        [](const S& s, const mjData* d, const TaskState& ts) { return ts.lamp_on && s.in_basket(d, O::GreenCube); },
        [] { Plan p = plan_press_button(); detail::append(p, plan_put_in_basket(O::GreenCube)); return p; }));
    v.push_back(detail::make_task("open_door", L, "open the door",
        {"swing the door open", "push the door open", "open the small door on the right"}, 90, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.door_open(d); },
        [] { return plan_door(true); }));

    // ---------------- pretraining suite (LIBERO-90-like) ----------------
    v.push_back(detail::make_task("pick_up_red_cube", P, "pick up the red cube",
        {"lift the red cube", "grab the red block and raise it", "pick the red cube up off the table"},
        100, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.lifted(d, O::RedCube) && s.grasped(d, O::RedCube); },
        [] { return plan_pick(O::RedCube); }));
    v.push_back(detail::make_task("pick_up_blue_cube", P, "pick up the blue cube",
        {"lift the blue cube", "grab the blue block and raise it", "pick the blue cube up off the table"},
        110, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.lifted(d, O::BlueCube) && s.grasped(d, O::BlueCube); },
        [] { return plan_pick(O::BlueCube); }));
    v.push_back(detail::make_task("put_blue_cube_in_basket", P, "put the blue cube in the basket",
        {"pick up the blue cube and place it in the basket", "drop the blue block into the basket",
         "move the blue cube into the basket"}, 190, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.in_basket(d, O::BlueCube); },
        [] { return plan_put_in_basket(O::BlueCube); }));
    v.push_back(detail::make_task("stack_red_on_blue", P, "stack the red cube on the blue cube",
        {"put the red cube on top of the blue cube", "place the red block onto the blue block",
         "pick up the red cube and set it on the blue one"}, 190, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.on(d, O::RedCube, O::BlueCube); },
        [] { return plan_stack(O::RedCube, O::BlueCube); }));
    v.push_back(detail::make_task("put_green_cube_on_plate", P, "put the green cube on the plate",
        {"place the green cube onto the plate", "pick up the green block and set it on the plate",
         "move the green cube onto the plate"}, 190, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.on(d, O::GreenCube, O::Plate, 0.05); },
        [] { return plan_put_on_plate(O::GreenCube); }));
    v.push_back(detail::make_task("push_plate_to_left", P, "push the plate to the left side of the table",
        {"slide the plate to the left", "move the plate leftward by pushing it",
         "push the plate over to the left side"}, 140,
        [] {
          LayoutSpec l;
          l.region[static_cast<int>(O::Plate)] = {0.30, 0.36, -0.12, -0.06};
          l.keep_out.push_back({0.20, 0.46, -0.24, 0.19});
          l.region[static_cast<int>(O::Basket)] = {0.57, 0.61, -0.10, 0.06};
          l.cube_in_basket[0] = l.cube_in_basket[1] = l.cube_in_basket[2] = true;
          return l;
        }(),
        [](const S& s, const mjData* d, const TaskState&) { return s.at(d, O::Plate, left_region()); },
        // hand turned across the push (along x): along y it caught the door's free end when
        // the plate starts near it
        [] { return plan_push(O::Plate, 0.05, left_region(), 0.015, 1.5707963267948966); }));
    v.push_back(detail::make_task("close_door", P, "close the door",
        {"swing the door shut", "push the door closed", "shut the small door on the right"}, 110,
        [] { LayoutSpec l; l.door_min = 0.9; l.door_max = 1.2; return l; }(),
        [](const S& s, const mjData* d, const TaskState&) { return s.door_closed(d); },
        [] { return plan_door(false); }));
    v.push_back(detail::make_task("push_red_cube_to_right", P, "push the red cube to the right side of the table",
        {"slide the red cube to the right", "move the red block rightward by pushing it",
         "push the red cube over to the right side"}, 110,
        [] {
          LayoutSpec l;
          l.region[static_cast<int>(O::RedCube)] = {0.36, 0.46, 0.02, 0.10};
          l.keep_out.push_back({0.28, 0.54, -0.24, 0.16});
          l.region[static_cast<int>(O::Plate)] = {0.60, 0.64, -0.20, -0.16};
          l.region[static_cast<int>(O::Basket)] = {0.62, 0.66, 0.03, 0.06};
          l.cube_in_basket[1] = l.cube_in_basket[2] = true;
          return l;
        }(),
        [](const S& s, const mjData* d, const TaskState&) { return s.at(d, O::RedCube, right_region()); },
        // hand turned across the push: along y it reached the cabinet side and the closed
        // drawer's front when the cube starts near them (11 of 100 seeds failed)
        [] { return plan_push(O::RedCube, kCubeHalf * 1.2, right_region(), 0.02, 1.5707963267948966); }));
    v.push_back(detail::make_task("put_green_cube_in_drawer", P, "put the green cube in the drawer",
        {"place the green cube into the open drawer", "drop the green block in the drawer",
         "store the green cube in the drawer"}, 180, drawer_open,
        [](const S& s, const mjData* d, const TaskState&) { return s.in_drawer(d, O::GreenCube); },
        [] { return plan_put_in_drawer(O::GreenCube); }));
    v.push_back(detail::make_task("open_drawer_and_put_blue_cube_in", P,
        "open the drawer and put the blue cube in it",
        {"pull the drawer open, then place the blue cube inside",
         "open the cabinet drawer and drop the blue block in it",
         "slide the drawer out and store the blue cube in it"}, 300, base,
        [](const S& s, const mjData* d, const TaskState&) { return s.in_drawer(d, O::BlueCube) && s.drawer_open(d); },
        [] { Plan p = plan_open_drawer(); detail::append(p, plan_put_in_drawer(O::BlueCube)); return p; }));
    return v;
  }();
  return tasks;
}

/// \brief Names of the tasks of one suite, in registry order.
inline std::vector<std::string> task_names(TaskSuite suite) {
  std::vector<std::string> names;
  for (const Task& t : all_tasks())
    if (t.suite == suite) names.push_back(t.name);
  return names;
}

/// \brief The task called `name`.
/// \throws lvla::Error listing the valid names when there is none.
inline const Task& find_task(const std::string& name) {
  for (const Task& t : all_tasks())
    if (t.name == name) return t;
  std::string valid;
  for (const Task& t : all_tasks()) valid += (valid.empty() ? "" : ", ") + t.name;
  throw Error("unknown sim task '" + name + "'; valid tasks: " + valid);
}

/// \brief The task with registry index `id` (0-based; lifelong tasks first).
inline const Task& find_task(int id) {
  const int n = static_cast<int>(all_tasks().size());
  LVLA_CHECK(id >= 0 && id < n, "sim task id must be in [0, ", n, "), got ", id);
  return all_tasks()[static_cast<std::size_t>(id)];
}

/// \brief A sampled initial layout: object poses (x, y, yaw), drawer, door, arm joints.
struct Layout {
  double x[kNumObjects], y[kNumObjects], yaw[kNumObjects];
  bool in_basket[3] = {false, false, false};  ///< cubes resting on the basket floor
  double drawer = 0.0;
  double door = 0.0;
  Vec7 arm;
};

/// \brief How the initial states of a task's episodes vary.
///
/// `Narrow` (the default, LIBERO-like): the task has one nominal layout, drawn once from its
/// regions with a seed derived from its name, and every episode moves each free object by at
/// most a jitter (EnvOptions::layout_jitter) from it, as LIBERO's BDDL init regions span a few
/// centimetres per object. `Wide`: every episode draws every object from the task's whole
/// regions (for most tasks the whole table), a much harder visual generalisation problem.
enum class LayoutSpread { Narrow, Wide };

inline constexpr EnumName<LayoutSpread> kLayoutSpreadNames[] = {{LayoutSpread::Narrow, "narrow"},
                                                                {LayoutSpread::Wide, "wide"}};

inline const char* layout_spread_name(LayoutSpread s) { return enum_name(kLayoutSpreadNames, s, "layout spread"); }

/// \throws lvla::Error for anything but "narrow" and "wide".
inline LayoutSpread layout_spread_from_name(const std::string& name) {
  return enum_from_name(kLayoutSpreadNames, name, "layout spread");
}

namespace detail {

/// Whether object index `i` is a cube that the spec starts inside the basket.
inline bool starts_in_basket(const LayoutSpec& spec, int i) {
  return i <= static_cast<int>(Object::BlueCube) && spec.cube_in_basket[i];
}

/// Whether an object of footprint `r` at (x, y) is clear of the fixed obstacles, the task's
/// keep-out areas (those it does not place the object in itself) and the first `placed` objects
/// of `order` already in `lay`.
inline bool placement_free(const LayoutSpec& spec, const Region& reg, const Layout& lay, const Object* order,
                           int placed, double x, double y, double r) {
  static const std::vector<Region> fixed = fixed_keep_out();
  for (const Region& b : fixed)
    if (circle_hits_rect(x, y, r, b)) return false;
  for (const Region& b : spec.keep_out) {
    const bool own = reg.x_min >= b.x_min && reg.x_max <= b.x_max && reg.y_min >= b.y_min && reg.y_max <= b.y_max;
    if (!own && circle_hits_rect(x, y, r, b)) return false;
  }
  for (int j = 0; j < placed; ++j) {
    const int q = static_cast<int>(order[j]);
    if (starts_in_basket(spec, q)) continue;
    const double dx = x - lay.x[q], dy = y - lay.y[q];
    const double rr = r + object_footprint(order[j]);
    if (dx * dx + dy * dy < rr * rr) return false;
  }
  return true;
}

/// Placement order: the large objects first, so the cubes fill the space left.
inline const Object* placement_order() {
  static const Object order[kNumObjects] = {Object::Basket, Object::Plate, Object::RedCube, Object::GreenCube,
                                            Object::BlueCube};
  return order;
}

/// Cubes that start inside the basket sit in three slots on its floor.
inline void place_in_basket(Layout& lay, int cube) {
  const double sx[3] = {-0.035, 0.035, 0.0}, sy[3] = {-0.035, -0.035, 0.035};
  lay.x[cube] = lay.x[static_cast<int>(Object::Basket)] + sx[cube];
  lay.y[cube] = lay.y[static_cast<int>(Object::Basket)] + sy[cube];
}

/// Draws the drawer, the door and the arm of an episode (the same for both spreads).
inline void sample_articulations(const LayoutSpec& spec, Layout& lay, Rng& rng) {
  lay.drawer = rng.uniform(spec.drawer_min, spec.drawer_max);
  lay.door = rng.uniform(spec.door_min, spec.door_max);
  lay.arm = home_joint_pos();
  for (int j = 0; j < kArmDof; ++j) lay.arm[j] += rng.uniform(-spec.arm_noise, spec.arm_noise);
}

}  // namespace detail

/// \brief Draws a layout of `spec` with non-overlapping footprints (rejection sampling over the
/// whole regions: the `Wide` spread).
/// \throws lvla::Error when no valid layout is found (the spec's regions are too crowded).
inline Layout sample_layout(const LayoutSpec& spec, Rng& rng) {
  const Object* order = detail::placement_order();
  Layout lay;
  for (int restart = 0; restart < 200; ++restart) {
    bool ok = true;
    for (int k = 0; k < kNumObjects && ok; ++k) {
      const Object o = order[k];
      const int i = static_cast<int>(o);
      if (detail::starts_in_basket(spec, i)) {
        detail::place_in_basket(lay, i);
        continue;
      }
      const double r = object_footprint(o);
      const Region& reg = spec.region[i];
      bool placed = false;
      for (int attempt = 0; attempt < 100 && !placed; ++attempt) {
        const double x = rng.uniform(reg.x_min, reg.x_max);
        const double y = rng.uniform(reg.y_min, reg.y_max);
        if (detail::placement_free(spec, reg, lay, order, k, x, y, r)) {
          lay.x[i] = x;
          lay.y[i] = y;
          placed = true;
        }
      }
      ok = placed;
    }
    if (ok) {
      for (int i = 0; i < 3; ++i) lay.in_basket[i] = spec.cube_in_basket[i];
      for (int i = 0; i < kNumObjects; ++i)
        lay.yaw[i] = i <= static_cast<int>(Object::BlueCube) ? rng.uniform(-spec.cube_yaw, spec.cube_yaw) : 0.0;
      detail::sample_articulations(spec, lay, rng);
      return lay;
    }
  }
  throw Error("sample_layout: no non-overlapping layout found; the task's object regions are too crowded");
}

/// \brief Seed of a task's nominal layout: FNV-1a of its name, so it never changes with the
/// registry's order.
inline std::uint64_t nominal_layout_seed(const std::string& task_name) {
  std::uint64_t h = 1469598103934665603ull;
  for (unsigned char c : task_name) {
    h ^= c;
    h *= 1099511628211ull;
  }
  return h;
}

/// \brief The task's nominal layout (the centre of its `Narrow` spread): one draw of
/// sample_layout from the task's regions, seeded by nominal_layout_seed.
inline Layout nominal_layout(const Task& task) {
  Rng rng(nominal_layout_seed(task.name));
  return sample_layout(task.layout, rng);
}

/// \brief Draws an episode's layout near `nominal` (the `Narrow` spread): every free object moves
/// by up to `jitter` metres in x and y (kept inside its region and clear of obstacles and the
/// other objects), a cube's yaw by up to half the spec's cube_yaw; drawer, door and arm are
/// drawn as by sample_layout. Falls back to the nominal positions if no clear placement is found.
/// \throws lvla::Error when `jitter` is negative or not finite.
inline Layout sample_layout_near(const LayoutSpec& spec, const Layout& nominal, double jitter, Rng& rng) {
  LVLA_CHECK(std::isfinite(jitter) && jitter >= 0.0, "sample_layout_near: jitter must be >= 0 (metres), got ", jitter);
  const Object* order = detail::placement_order();
  Layout lay = nominal;
  bool ok = false;
  for (int restart = 0; restart < 50 && !ok; ++restart) {
    ok = true;
    for (int k = 0; k < kNumObjects && ok; ++k) {
      const int i = static_cast<int>(order[k]);
      if (detail::starts_in_basket(spec, i)) {
        detail::place_in_basket(lay, i);
        continue;
      }
      const Region& reg = spec.region[i];
      const double r = object_footprint(order[k]);
      bool placed = false;
      for (int attempt = 0; attempt < 50 && !placed; ++attempt) {
        const double x = std::clamp(nominal.x[i] + rng.uniform(-jitter, jitter), reg.x_min, reg.x_max);
        const double y = std::clamp(nominal.y[i] + rng.uniform(-jitter, jitter), reg.y_min, reg.y_max);
        if (detail::placement_free(spec, reg, lay, order, k, x, y, r)) {
          lay.x[i] = x;
          lay.y[i] = y;
          placed = true;
        }
      }
      ok = placed;
    }
  }
  if (!ok) lay = nominal;
  for (int i = 0; i < kNumObjects; ++i)
    lay.yaw[i] = i <= static_cast<int>(Object::BlueCube)
                     ? std::clamp(nominal.yaw[i] + rng.uniform(-0.5 * spec.cube_yaw, 0.5 * spec.cube_yaw),
                                  -spec.cube_yaw, spec.cube_yaw)
                     : 0.0;
  detail::sample_articulations(spec, lay, rng);
  return lay;
}

}  // namespace sim
}  // namespace lvla
