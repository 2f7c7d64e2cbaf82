// Building blocks of the scripted experts: phases of TCP waypoints and the primitives built from
// them (pick, place, press, push, open / close a drawer or a door).
//
// A plan is a list of phases. Each phase computes its target TCP pose and gripper command from
// the live simulator state every control step, so an expert corrects for objects that move; it
// ends when the TCP is within tolerance (after a minimum number of steps), when its own `done`
// condition holds, or after `max_steps`. The action is a proportional step toward the target,
// saturated to the phase's speed. Experts read the simulator state directly (privileged
// information), as LIBERO's demonstrations come from people who see the scene.
#pragma once

#include <algorithm>
#include <cmath>
#include <functional>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "lvla/core/enum_names.hpp"
#include "lvla/core/error.hpp"
#include "lvla/sim/controller.hpp"
#include "lvla/sim/scene.hpp"

namespace lvla {
namespace sim {

/// \brief Episode state outside mjData that predicates may read.
struct TaskState {
  bool lamp_on = false;  ///< latched: the button has been pressed this episode
};

/// \brief What an expert phase sees at each control step.
struct ExpertView {
  const Scene& scene;
  const mjData* d;
  const TaskState& state;
  Vec3 tcp;    ///< (3) TCP position
  Mat3 rot;    ///< (3, 3) TCP orientation
  double yaw;  ///< finger-axis yaw of the TCP
  Vec3 anchor = Vec3::Zero();  ///< (3) TCP position when the running phase began
};

/// \brief Target of one control step: TCP position, finger-axis yaw and gripper command.
struct ExpertTarget {
  Vec3 pos = Vec3::Zero();  ///< (3) world TCP position
  double yaw = 0.0;         ///< finger-axis yaw (rad), tool pointing down
  bool keep_yaw = false;    ///< keep the current yaw (only level the tool)
  double grip = -1.0;       ///< -1 open, +1 close
};

/// \brief One phase of a scripted plan.
struct Phase {
  std::string name;                                   ///< for logs and tests
  std::function<ExpertTarget(const ExpertView&)> target;  ///< recomputed every step
  std::function<bool(const ExpertView&)> done;        ///< optional completion test
  double tolerance = 0.01;  ///< position tolerance (m) that completes the phase (when no `done`)
  int min_steps = 0;        ///< steps to spend at least (e.g. waiting for the fingers)
  int max_steps = 60;       ///< steps after which the phase gives up and the next begins
  double max_speed = 0.4;   ///< largest position action norm (0.4 = 2 cm per step)
  double gain = 0.8;        ///< position action per unit of remaining error (in action units)
  bool travel = false;      ///< a travel phase at the carry height (pick approach, place carry)
  /// The primitive that built the phase ("open_drawer", ...; empty for hand-made phases), so
  /// that a style option (with_drawer_approach) can find and replace that primitive's phases.
  std::string primitive;
};

/// A plan: phases run in order; after the last one the expert holds still.
using Plan = std::vector<Phase>;

/// Height at which the expert carries objects (m).
constexpr double kCarryHeight = 0.15;

namespace detail {

/// Cube yaw folded to the grasp yaw nearest the home orientation, in [-pi/4, pi/4].
inline double cube_grasp_yaw(const Scene& s, const mjData* d, Object o) {
  const Mat3 R = s.object_rot(d, o);
  const double phi = std::atan2(R(1, 0), R(0, 0));
  const double quarter = 1.5707963267948966;
  double y = std::fmod(phi, quarter);
  if (y > quarter / 2) y -= quarter;
  if (y < -quarter / 2) y += quarter;
  return y;
}

inline ExpertTarget make_target(const Vec3& p, double yaw, double grip, bool keep_yaw = false) {
  ExpertTarget t;
  t.pos = p;
  t.yaw = yaw;
  t.grip = grip;
  t.keep_yaw = keep_yaw;
  return t;
}

inline Phase phase(std::string name, std::function<ExpertTarget(const ExpertView&)> target,
                   double tolerance, int max_steps, double max_speed = 0.4, int min_steps = 0,
                   std::function<bool(const ExpertView&)> done = nullptr) {
  Phase p;
  p.name = std::move(name);
  p.target = std::move(target);
  p.tolerance = tolerance;
  p.max_steps = max_steps;
  p.max_speed = max_speed;
  p.min_steps = min_steps;
  p.done = std::move(done);
  return p;
}

inline void append(Plan& plan, Plan more) {
  for (auto& p : more) plan.push_back(std::move(p));
}

inline Plan tagged(Plan plan, const char* primitive) {
  for (Phase& p : plan) p.primitive = primitive;
  return plan;
}

}  // namespace detail

/// \brief Approach a cube from above, descend, close the fingers and lift it.
///
/// The approach travels at the carry height: at 12 cm the pads (1.5 cm below the TCP, so at
/// 10.5 cm) caught on the cabinet top (12 cm) and pass within millimetres of the open drawer's
/// front (10.1 cm) and through the door panel (11 cm) when a pick follows a drawer or button
/// phase and its path crosses them.
inline Plan plan_pick(Object o) {
  using detail::make_target;
  Plan plan;
  plan.push_back(detail::phase("approach", [o](const ExpertView& v) {
    const Vec3 p = v.scene.object_pos(v.d, o);
    return make_target(Vec3(p.x(), p.y(), kCarryHeight), detail::cube_grasp_yaw(v.scene, v.d, o), -1.0);
  }, 0.012, 60));
  plan.back().travel = true;
  plan.push_back(detail::phase("descend", [o](const ExpertView& v) {
    const Vec3 p = v.scene.object_pos(v.d, o);
    return make_target(Vec3(p.x(), p.y(), p.z() + 0.002), detail::cube_grasp_yaw(v.scene, v.d, o), -1.0);
  }, 0.006, 40, 0.3));
  plan.push_back(detail::phase("close", [](const ExpertView& v) {
    return make_target(v.anchor, v.yaw, 1.0, true);
  }, 1.0, 7, 0.0, 7));
  plan.push_back(detail::phase("lift", [](const ExpertView& v) {
    return make_target(Vec3(v.anchor.x(), v.anchor.y(), kCarryHeight), v.yaw, 1.0, true);
  }, 0.015, 40, 0.35));
  return detail::tagged(std::move(plan), "pick");
}

/// \brief Carry the held object above `dest(view)` (x, y), lower the TCP to `release_z(view)`,
/// open the fingers and retreat upward.
inline Plan plan_place(std::function<Eigen::Vector2d(const ExpertView&)> dest,
                       std::function<double(const ExpertView&)> release_z) {
  using detail::make_target;
  Plan plan;
  plan.push_back(detail::phase("carry", [dest](const ExpertView& v) {
    const Eigen::Vector2d xy = dest(v);
    return make_target(Vec3(xy.x(), xy.y(), kCarryHeight), v.yaw, 1.0, true);
  }, 0.012, 80));
  plan.back().travel = true;
  plan.push_back(detail::phase("lower", [dest, release_z](const ExpertView& v) {
    const Eigen::Vector2d xy = dest(v);
    return make_target(Vec3(xy.x(), xy.y(), release_z(v)), v.yaw, 1.0, true);
  }, 0.007, 50, 0.25));
  plan.push_back(detail::phase("release", [](const ExpertView& v) {
    return make_target(v.anchor, v.yaw, -1.0, true);
  }, 1.0, 5, 0.0, 5));
  plan.push_back(detail::phase("retreat", [](const ExpertView& v) {
    return make_target(Vec3(v.anchor.x(), v.anchor.y(), kCarryHeight), v.yaw, -1.0, true);
  }, 0.02, 30));
  return detail::tagged(std::move(plan), "place");
}

/// \brief Pick cube `o` and place it on cube `base` (stacking).
inline Plan plan_stack(Object o, Object base) {
  Plan plan = plan_pick(o);
  detail::append(plan, plan_place(
      [base](const ExpertView& v) -> Eigen::Vector2d { return v.scene.object_pos(v.d, base).head<2>(); },
      [base](const ExpertView& v) { return v.scene.object_pos(v.d, base).z() + 2 * kCubeHalf + 0.008; }));
  return plan;
}

/// \brief Pick cube `o` and drop it into the basket.
inline Plan plan_put_in_basket(Object o) {
  Plan plan = plan_pick(o);
  detail::append(plan, plan_place(
      [](const ExpertView& v) -> Eigen::Vector2d { return v.scene.object_pos(v.d, Object::Basket).head<2>(); },
      [](const ExpertView& v) { return v.scene.object_pos(v.d, Object::Basket).z() + 0.085; }));
  return plan;
}

/// \brief Pick cube `o` and set it on the plate.
inline Plan plan_put_on_plate(Object o) {
  Plan plan = plan_pick(o);
  detail::append(plan, plan_place(
      [](const ExpertView& v) -> Eigen::Vector2d { return v.scene.object_pos(v.d, Object::Plate).head<2>(); },
      [](const ExpertView& v) { return v.scene.object_pos(v.d, Object::Plate).z() + 0.006 + kCubeHalf + 0.01; }));
  return plan;
}

/// \brief Pick cube `o` and drop it into the exposed part of the (open) drawer.
inline Plan plan_put_in_drawer(Object o) {
  Plan plan = plan_pick(o);
  detail::append(plan, plan_place(
      [](const ExpertView& v) -> Eigen::Vector2d {
        const double q = v.scene.drawer_pos(v.d);
        return Eigen::Vector2d(std::min(0.54 - q, 0.44), Scene::drawer_y());
      },
      [](const ExpertView&) { return 0.10; }));
  return plan;
}

/// \brief Close the fingers and press the button down until the lamp latches.
inline Plan plan_press_button() {
  using detail::make_target;
  Plan plan;
  const Vec3 b = Scene::button_pos_world();
  plan.push_back(detail::phase("approach", [b](const ExpertView&) {
    return make_target(Vec3(b.x(), b.y(), 0.12), 0.0, 1.0);
  }, 0.012, 60));
  plan.push_back(detail::phase("press", [b](const ExpertView&) {
    return make_target(Vec3(b.x(), b.y(), 0.03), 0.0, 1.0);
  }, 0.002, 40, 0.25, 0, [](const ExpertView& v) { return v.state.lamp_on; }));
  plan.push_back(detail::phase("retreat", [b](const ExpertView&) {
    return make_target(Vec3(b.x(), b.y(), 0.12), 0.0, 1.0);
  }, 0.02, 30));
  return detail::tagged(std::move(plan), "press_button");
}

/// \brief How the scripted expert opens the drawer (plan_open_drawer).
///
/// - Gap (the default, and every shipped result before this option): above the gap between the
///   handle bar and the drawer front at z 0.13, straight down into it, pull. Every aim is an
///   absolute x, so the descent must hit a gap about 2 cm wide: an aim 0.75 cm too far or
///   1.75 cm too near fails (sim_drawer_tolerance, docs/experiments/drawer-tolerance.md).
/// - Contact: in over the bar at z 0.10 (the pads, 1.5 cm below the TCP, pass 1.3 cm over the
///   bar's top and below the front's), then along +x at under 1 cm per step, aiming 3 cm beyond
///   the gap, until the drawer front stops the fingers (the TCP past the gap's near edge and
///   still, under 0.5 mm a step, for two steps); down to z 0.065 6 mm back from where they
///   stopped, and pull. Where the fingers come down is set by the front they touched, not by
///   an absolute aim, so an aim off by up to 2.5 cm either way still opens the drawer. It takes
///   about 12 more steps than Gap. On its demonstrations the paper-preset offline Joint (gripper
///   state, TCP target) opens the drawer in 98 % of episodes against 71 and reaches 81.2 % on
///   the ten tasks against 78.9 (docs/experiments/contact-drawer-expert.md); Gap stays the
///   default because every other figure was made with it.
enum class DrawerApproach { Gap, Contact };

inline constexpr EnumName<DrawerApproach> kDrawerApproachNames[] = {{DrawerApproach::Gap, "gap"},
                                                                    {DrawerApproach::Contact, "contact"}};

inline const char* drawer_approach_name(DrawerApproach a) { return enum_name(kDrawerApproachNames, a, "drawer approach"); }

/// \throws lvla::Error for anything but "gap" and "contact".
inline DrawerApproach drawer_approach_from_name(const std::string& name) {
  return enum_from_name(kDrawerApproachNames, name, "drawer approach");
}

/// \brief Hook the closed fingers behind the drawer handle and pull the drawer open.
///
/// `approach` picks how the fingers get behind the handle (DrawerApproach). `x_bias` (m) shifts
/// the plan's absolute x aims, as a policy that misjudges where the drawer is would (for
/// tolerance studies; 0 in every task): with Gap every aim, with Contact the approach and the
/// entry (the descent is relative to where the front stopped the fingers, the pull follows the
/// drawer). A Contact plan keeps where the fingers stopped between its phases: build one for
/// each episode.
inline Plan plan_open_drawer(DrawerApproach approach = DrawerApproach::Gap, double x_bias = 0.0) {
  using detail::make_target;
  const double y = Scene::drawer_y();
  const double z = 0.065;
  const double b = x_bias;
  Plan plan;
  if (approach == DrawerApproach::Gap) {
    plan.push_back(detail::phase("approach", [y, b](const ExpertView& v) {
      return make_target(Vec3(v.scene.drawer_gap_x(v.d) + b, y, 0.13), 0.0, 1.0);
    }, 0.01, 60));
    plan.push_back(detail::phase("descend", [y, z, b](const ExpertView& v) {
      return make_target(Vec3(v.scene.drawer_gap_x(v.d) + b, y, z), 0.0, 1.0);
    }, 0.006, 40, 0.3));
    plan.push_back(detail::phase("pull", [y, z, b](const ExpertView& v) {
      return make_target(Vec3(v.scene.drawer_gap_x(v.d) + b - 0.04, y, z), 0.0, 1.0);
    }, 0.0, 60, 0.3, 0, [](const ExpertView& v) { return v.scene.drawer_pos(v.d) > 0.135; }));
  } else {
    const double z_enter = 0.10;
    // where the front stopped the fingers: the entry's done test writes it, the descent reads
    // it. Copies of the plan share it, so each plan runs one episode (Task::expert_plan and
    // with_drawer_approach build a fresh one for every episode).
    struct Stop {
      double x = 0.0, last = -1.0;
      int still = 0;
    };
    auto stop = std::make_shared<Stop>();
    plan.push_back(detail::phase("approach", [y, b, z_enter](const ExpertView& v) {
      return make_target(Vec3(v.scene.drawer_handle_front_x(v.d) - 0.03 + b, y, z_enter), 0.0, 1.0);
    }, 0.01, 60));
    plan.push_back(detail::phase("enter", [y, b, z_enter](const ExpertView& v) {
      return make_target(Vec3(v.scene.drawer_gap_x(v.d) + 0.03 + b, y, z_enter), 0.0, 1.0);
    }, 0.0, 40, 0.2, 0, [stop](const ExpertView& v) {
      const double x = v.tcp.x();
      const bool still = x > v.scene.drawer_gap_x(v.d) - 0.01 && std::abs(x - stop->last) < 0.0005;
      stop->still = still ? stop->still + 1 : 0;
      stop->last = x;
      stop->x = x;
      return stop->still >= 2;
    }));
    plan.push_back(detail::phase("descend", [y, z, stop](const ExpertView&) {
      return make_target(Vec3(stop->x - 0.006, y, z), 0.0, 1.0);
    }, 0.006, 40, 0.3));
    plan.push_back(detail::phase("pull", [y, z](const ExpertView& v) {
      return make_target(Vec3(v.scene.drawer_gap_x(v.d) - 0.04, y, z), 0.0, 1.0);
    }, 0.0, 60, 0.3, 0, [](const ExpertView& v) { return v.scene.drawer_pos(v.d) > 0.135; }));
  }
  plan.push_back(detail::phase("retreat", [y](const ExpertView& v) {
    return make_target(Vec3(v.tcp.x(), y, 0.14), 0.0, 1.0);
  }, 0.02, 30));
  return detail::tagged(std::move(plan), "open_drawer");
}

/// \brief Push the drawer shut by its handle.
inline Plan plan_close_drawer() {
  using detail::make_target;
  const double y = Scene::drawer_y();
  const double z = 0.065;
  Plan plan;
  plan.push_back(detail::phase("approach", [y](const ExpertView& v) {
    return make_target(Vec3(v.scene.drawer_handle_front_x(v.d) - 0.035, y, 0.13), 0.0, 1.0);
  }, 0.01, 60));
  plan.push_back(detail::phase("descend", [y, z](const ExpertView& v) {
    return make_target(Vec3(v.scene.drawer_handle_front_x(v.d) - 0.035, y, z), 0.0, 1.0);
  }, 0.006, 40, 0.3));
  plan.push_back(detail::phase("push", [y, z](const ExpertView& v) {
    return make_target(Vec3(v.scene.drawer_handle_front_x(v.d) + 0.03, y, z), 0.0, 1.0);
  }, 0.0, 60, 0.3, 0, [](const ExpertView& v) { return v.scene.drawer_pos(v.d) < 0.004; }));
  plan.push_back(detail::phase("retreat", [y](const ExpertView& v) {
    return make_target(Vec3(v.tcp.x() - 0.02, y, 0.14), 0.0, 1.0);
  }, 0.02, 30));
  return detail::tagged(std::move(plan), "close_drawer");
}

/// \brief Push object `o` (footprint radius `radius`) along the table until it lies in `goal`,
/// aiming at the region's centre, with the closed fingers at height `push_z` and the finger
/// axis at `yaw` (0: along world y, so the 13 cm wide hand lies along y; pi/2 turns it along x,
/// leaving 3 cm on either side in y).
inline Plan plan_push(Object o, double radius, Region goal, double push_z, double yaw = 0.0) {
  using detail::make_target;
  const Eigen::Vector2d g(0.5 * (goal.x_min + goal.x_max), 0.5 * (goal.y_min + goal.y_max));
  auto dir = [o, g](const ExpertView& v) -> Eigen::Vector2d {
    const Eigen::Vector2d p = v.scene.object_pos(v.d, o).head<2>();
    const Eigen::Vector2d u = g - p;
    const double n = u.norm();
    return n > 1e-6 ? Eigen::Vector2d(u / n) : Eigen::Vector2d(1, 0);
  };
  Plan plan;
  plan.push_back(detail::phase("approach", [o, radius, dir, yaw](const ExpertView& v) {
    const Eigen::Vector2d b = v.scene.object_pos(v.d, o).head<2>() - dir(v) * (radius + 0.035);
    return make_target(Vec3(b.x(), b.y(), 0.10), yaw, 1.0);
  }, 0.01, 60));
  plan.push_back(detail::phase("descend", [o, radius, dir, push_z, yaw](const ExpertView& v) {
    const Eigen::Vector2d b = v.scene.object_pos(v.d, o).head<2>() - dir(v) * (radius + 0.035);
    return make_target(Vec3(b.x(), b.y(), push_z), yaw, 1.0);
  }, 0.006, 40, 0.3));
  plan.push_back(detail::phase("push", [o, radius, dir, push_z, yaw](const ExpertView& v) {
    const Eigen::Vector2d u = dir(v);
    const Eigen::Vector2d b = v.scene.object_pos(v.d, o).head<2>() - u * (radius + 0.014) + u * 0.04;
    return make_target(Vec3(b.x(), b.y(), push_z), yaw, 1.0);
  }, 0.0, 90, 0.25, 0, [o, goal, g](const ExpertView& v) {
    const Vec3 p = v.scene.object_pos(v.d, o);
    const Region inner{goal.x_min + 0.01, goal.x_max - 0.01, goal.y_min + 0.01, goal.y_max - 0.01};
    return inner.contains(p.x(), p.y());
  }));
  plan.push_back(detail::phase("retreat", [yaw](const ExpertView& v) {
    return make_target(Vec3(v.anchor.x(), v.anchor.y(), 0.12), yaw, 1.0);
  }, 0.02, 30));
  return detail::tagged(std::move(plan), "push");
}

/// \brief Swing the door open (`open` = true) or shut by pushing its panel along the arc.
inline Plan plan_door(bool open) {
  using detail::make_target;
  const Eigen::Vector2d h = Scene::door_hinge();
  const double rho = 0.11, offset = 0.026, z = 0.07;
  // contact point on the panel at angle th, on the side that pushes the right way
  auto contact = [h, rho, offset, open](double th) -> Eigen::Vector2d {
    const Eigen::Vector2d e(std::sin(th), std::cos(th));
    const Eigen::Vector2d n(std::cos(th), -std::sin(th));
    return h + rho * e + (open ? -offset : offset) * n;
  };
  const double lead = open ? 0.3 : -0.3;
  Plan plan;
  plan.push_back(detail::phase("approach", [contact](const ExpertView& v) {
    const Eigen::Vector2d c = contact(v.scene.door_angle(v.d));
    return make_target(Vec3(c.x(), c.y(), 0.14), 0.0, 1.0);
  }, 0.01, 60));
  plan.push_back(detail::phase("descend", [contact, z](const ExpertView& v) {
    const Eigen::Vector2d c = contact(v.scene.door_angle(v.d));
    return make_target(Vec3(c.x(), c.y(), z), 0.0, 1.0);
  }, 0.006, 40, 0.3));
  plan.push_back(detail::phase("swing", [contact, z, lead](const ExpertView& v) {
    const Eigen::Vector2d c = contact(v.scene.door_angle(v.d) + lead);
    return make_target(Vec3(c.x(), c.y(), z), 0.0, 1.0);
  }, 0.0, 90, 0.3, 0, [open](const ExpertView& v) {
    const double th = v.scene.door_angle(v.d);
    return open ? th > 1.15 : th < 0.05;
  }));
  plan.push_back(detail::phase("retreat", [](const ExpertView& v) {
    return make_target(Vec3(v.anchor.x(), v.anchor.y(), 0.15), 0.0, 1.0);
  }, 0.02, 30));
  return detail::tagged(std::move(plan), "door");
}

/// \brief `plan` with every run of phases built by plan_open_drawer rebuilt in the `approach`
/// style (Gap leaves the plan as built, since every task builds its plan with Gap).
inline Plan with_drawer_approach(Plan plan, DrawerApproach approach) {
  if (approach == DrawerApproach::Gap) return plan;
  Plan out;
  for (std::size_t i = 0; i < plan.size();) {
    if (plan[i].primitive != "open_drawer") {
      out.push_back(std::move(plan[i++]));
      continue;
    }
    while (i < plan.size() && plan[i].primitive == "open_drawer") ++i;
    detail::append(out, plan_open_drawer(approach));
  }
  return out;
}

/// \brief Runs a plan: one action per control step from the live state.
class PlanRunner {
 public:
  PlanRunner() = default;
  explicit PlanRunner(Plan plan) : plan_(std::move(plan)) {}

  /// True once every phase has completed.
  bool finished() const { return phase_ >= plan_.size(); }
  /// Index of the running phase (== plan size when finished).
  std::size_t phase_index() const { return phase_; }
  /// Name of the running phase ("hold" when finished).
  std::string phase_name() const { return finished() ? "hold" : plan_[phase_].name; }
  /// TCP position the last act() steered toward: the running phase's target, or, once the plan
  /// is done, the TCP position it held (zero before the first act()).
  const Vec3& last_target() const { return last_target_; }

  /// \brief Next 7-D action in [-1, 1] for the state seen through `view`.
  Eigen::Matrix<double, 7, 1> act(ExpertView view) {
    Eigen::Matrix<double, 7, 1> a = Eigen::Matrix<double, 7, 1>::Zero();
    if (steps_in_phase_ == 0) anchor_ = view.tcp;
    view.anchor = anchor_;
    // advance past completed phases (a phase that completes on entry takes no step)
    while (!finished()) {
      const Phase& ph = plan_[phase_];
      const ExpertTarget t = ph.target(view);
      const bool reached = ph.done ? ph.done(view) : (t.pos - view.tcp).norm() < ph.tolerance;
      if ((reached && steps_in_phase_ >= ph.min_steps) || steps_in_phase_ >= ph.max_steps) {
        ++phase_;
        steps_in_phase_ = 0;
        last_grip_ = t.grip;
        anchor_ = view.tcp;
        view.anchor = anchor_;
        continue;
      }
      ++steps_in_phase_;
      last_target_ = t.pos;
      return action_toward(view, t, ph.max_speed, ph.gain);
    }
    // plan done: hold the pose with the last gripper command
    last_target_ = view.tcp;
    a[6] = last_grip_;
    return a;
  }

 private:
  static Eigen::Matrix<double, 7, 1> action_toward(const ExpertView& view, const ExpertTarget& t,
                                                   double max_speed, double gain) {
    Eigen::Matrix<double, 7, 1> a;
    Vec3 dp = gain * (t.pos - view.tcp) / kActionPosScale;
    const double n = dp.norm();
    if (n > max_speed) dp *= max_speed / n;
    const double yaw = t.keep_yaw ? view.yaw : t.yaw;
    Vec3 dr = 0.8 * matrix_to_axis_angle(tool_down_rotation(yaw) * view.rot.transpose()) / kActionRotScale;
    const double nr = dr.norm();
    if (nr > 1.0) dr /= nr;
    a.head<3>() = dp;
    a.segment<3>(3) = dr;
    a[6] = t.grip;
    return a;
  }

  Plan plan_;
  std::size_t phase_ = 0;
  int steps_in_phase_ = 0;
  double last_grip_ = -1.0;
  Vec3 anchor_ = Vec3::Zero();
  Vec3 last_target_ = Vec3::Zero();
};

}  // namespace sim
}  // namespace lvla
