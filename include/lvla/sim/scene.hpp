// Named handles into the xArm7 tabletop scene and the LIBERO-style success predicates.
//
// A Scene resolves every body, joint, geom and actuator the tasks use once, and reads object
// poses and articulation states from an mjData. The predicates (On, In, Lifted, At, Open, Closed,
// Pressed) are pure functions of the simulator state plus the button latch, as LIBERO defines
// its goal predicates. It holds no state of its own beyond the ids.
#pragma once

#include <array>
#include <cmath>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <mujoco/mujoco.h>

#include "lvla/core/error.hpp"
#include "lvla/sim/controller.hpp"
#include "lvla/sim/model.hpp"

namespace lvla {
namespace sim {

/// The movable objects with a free joint.
enum class Object { RedCube = 0, GreenCube = 1, BlueCube = 2, Plate = 3, Basket = 4 };
/// Number of free objects.
constexpr int kNumObjects = 5;

/// \brief Name of an object as the MJCF spells its body ("red_cube", "plate", ...).
inline const char* object_name(Object o) {
  static const char* names[kNumObjects] = {"red_cube", "green_cube", "blue_cube", "plate", "basket"};
  return names[static_cast<int>(o)];
}

/// Half edge of a cube (m).
constexpr double kCubeHalf = 0.02;
/// Radius of the plate (m).
constexpr double kPlateRadius = 0.07;
/// Inner half width of the basket (m).
constexpr double kBasketInnerHalf = 0.07;
/// Height of the basket walls (m).
constexpr double kBasketWallTop = 0.06;
/// Drawer travel (m): 0 closed, 0.15 fully open.
constexpr double kDrawerTravel = 0.15;
/// Drawer position above which it counts as open (m).
constexpr double kDrawerOpenThreshold = 0.10;
/// Drawer position below which it counts as closed (m).
constexpr double kDrawerClosedThreshold = 0.01;
/// Button travel below which a press registers (m).
constexpr double kButtonPressThreshold = -0.007;
/// Door angle above which it counts as open (rad).
constexpr double kDoorOpenThreshold = 1.0;
/// Door angle below which it counts as closed (rad).
constexpr double kDoorClosedThreshold = 0.1;
/// Height of a cube centre that counts as lifted (m); a resting cube sits at 0.02.
constexpr double kLiftedHeight = 0.08;

/// \brief An axis-aligned rectangle on the table (world x, y in metres).
struct Region {
  double x_min, x_max, y_min, y_max;
  bool contains(double x, double y) const { return x >= x_min && x <= x_max && y >= y_min && y <= y_max; }
};

/// \brief Ids of everything the tasks, experts and controller touch, resolved by name.
class Scene {
 public:
  /// \throws lvla::Error naming the first missing element when `m` is not the tabletop scene.
  explicit Scene(const mjModel* m) : m_(m) {
    LVLA_CHECK(m != nullptr, "Scene: model is null");
    const char* joints[kArmDof] = {"joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7"};
    for (int i = 0; i < kArmDof; ++i) {
      const int j = require_id(m, mjOBJ_JOINT, joints[i]);
      arm_qpos_[i] = m->jnt_qposadr[j];
      arm_dof_[i] = m->jnt_dofadr[j];
    }
    for (int f = 0; f < 2; ++f) {
      const int j = require_id(m, mjOBJ_JOINT, f == 0 ? "left_finger_joint" : "right_finger_joint");
      finger_qpos_[f] = m->jnt_qposadr[j];
      finger_dof_[f] = m->jnt_dofadr[j];
    }
    for (int o = 0; o < kNumObjects; ++o) {
      const std::string name = object_name(static_cast<Object>(o));
      object_body_[o] = require_id(m, mjOBJ_BODY, name.c_str());
      const int j = require_id(m, mjOBJ_JOINT, (name + "_free").c_str());
      object_qpos_[o] = m->jnt_qposadr[j];
      object_dof_[o] = m->jnt_dofadr[j];
    }
    tcp_site_ = require_id(m, mjOBJ_SITE, "tcp");
    gripper_body_ = require_id(m, mjOBJ_BODY, "gripper");
    left_finger_body_ = require_id(m, mjOBJ_BODY, "left_finger");
    right_finger_body_ = require_id(m, mjOBJ_BODY, "right_finger");
    drawer_body_ = require_id(m, mjOBJ_BODY, "drawer");
    const int dj = require_id(m, mjOBJ_JOINT, "drawer_slide");
    drawer_qpos_ = m->jnt_qposadr[dj];
    drawer_dof_ = m->jnt_dofadr[dj];
    const int bj = require_id(m, mjOBJ_JOINT, "button_press");
    button_qpos_ = m->jnt_qposadr[bj];
    button_dof_ = m->jnt_dofadr[bj];
    const int hj = require_id(m, mjOBJ_JOINT, "door_hinge");
    door_qpos_ = m->jnt_qposadr[hj];
    door_dof_ = m->jnt_dofadr[hj];
    door_body_ = require_id(m, mjOBJ_BODY, "door");
    lamp_geom_ = require_id(m, mjOBJ_GEOM, "lamp");
    button_body_ = require_id(m, mjOBJ_BODY, "button");
    arm_actuator_ = require_id(m, mjOBJ_ACTUATOR, "act_joint1");
    finger_actuator_[0] = require_id(m, mjOBJ_ACTUATOR, "act_left_finger");
    finger_actuator_[1] = require_id(m, mjOBJ_ACTUATOR, "act_right_finger");
    LVLA_CHECK(m->nu == kArmDof + 2, "Scene: expected ", kArmDof + 2, " actuators, model has ", m->nu);
  }

  const mjModel* model() const { return m_; }

  // ---- robot ---------------------------------------------------------------------------------
  /// Arm joint positions (7).
  Vec7 arm_qpos(const mjData* d) const {
    Vec7 q;
    for (int i = 0; i < kArmDof; ++i) q[i] = d->qpos[arm_qpos_[i]];
    return q;
  }
  /// Finger openings (2), each in [0, 0.042] m.
  Eigen::Vector2d finger_qpos(const mjData* d) const {
    return Eigen::Vector2d(d->qpos[finger_qpos_[0]], d->qpos[finger_qpos_[1]]);
  }
  /// TCP position (3), world frame.
  Vec3 tcp_pos(const mjData* d) const { return Eigen::Map<const Vec3>(d->site_xpos + 3 * tcp_site_); }
  /// TCP orientation (3x3), world frame; column 2 is the approach axis.
  Mat3 tcp_rot(const mjData* d) const {
    return Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(d->site_xmat + 9 * tcp_site_);
  }

  int arm_qpos_adr(int i) const { return arm_qpos_[i]; }
  int arm_dof_adr(int i) const { return arm_dof_[i]; }
  int finger_qpos_adr(int f) const { return finger_qpos_[f]; }
  int finger_dof_adr(int f) const { return finger_dof_[f]; }
  int arm_actuator(int i) const { return arm_actuator_ + i; }
  int finger_actuator(int f) const { return finger_actuator_[f]; }
  int gripper_body() const { return gripper_body_; }
  int lamp_geom() const { return lamp_geom_; }

  // ---- objects -------------------------------------------------------------------------------
  /// World position (3) of an object's body frame (a cube's centre, the plate's centre, the
  /// basket's floor centre).
  Vec3 object_pos(const mjData* d, Object o) const {
    return Eigen::Map<const Vec3>(d->xpos + 3 * object_body_[static_cast<int>(o)]);
  }
  /// World orientation (3x3) of an object.
  Mat3 object_rot(const mjData* d, Object o) const {
    return Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(
        d->xmat + 9 * object_body_[static_cast<int>(o)]);
  }
  /// qpos address of an object's free joint (x, y, z, qw, qx, qy, qz).
  int object_qpos_adr(Object o) const { return object_qpos_[static_cast<int>(o)]; }
  int object_dof_adr(Object o) const { return object_dof_[static_cast<int>(o)]; }
  int object_body(Object o) const { return object_body_[static_cast<int>(o)]; }

  /// Drawer opening (m): 0 closed, 0.15 fully open.
  double drawer_pos(const mjData* d) const { return d->qpos[drawer_qpos_]; }
  int drawer_qpos_adr() const { return drawer_qpos_; }
  int drawer_body() const { return drawer_body_; }
  /// Button travel (m): 0 at rest, negative when pushed down.
  double button_pos(const mjData* d) const { return d->qpos[button_qpos_]; }
  /// Door angle (rad): 0 closed.
  double door_angle(const mjData* d) const { return d->qpos[door_qpos_]; }
  int door_qpos_adr() const { return door_qpos_; }
  int button_body() const { return button_body_; }
  int door_body() const { return door_body_; }

  /// World x of the drawer handle's front face (the side facing the robot).
  double drawer_handle_front_x(const mjData* d) const { return 0.58 - 0.165 - drawer_pos(d); }
  /// World x of the middle of the gap between handle bar and drawer front.
  double drawer_gap_x(const mjData* d) const { return 0.58 - 0.13 - drawer_pos(d); }
  /// World y of the drawer's centre line.
  static constexpr double drawer_y() { return 0.30; }
  /// World (x, y) of the drawer tray's centre.
  Eigen::Vector2d drawer_tray_center(const mjData* d) const {
    return Eigen::Vector2d(0.575 - drawer_pos(d), drawer_y());
  }
  /// World position of the button cap's centre at rest.
  static Vec3 button_pos_world() { return Vec3(0.25, -0.30, 0.028); }
  /// World (x, y) of the door hinge.
  static Eigen::Vector2d door_hinge() { return Eigen::Vector2d(0.40, -0.38); }

  // ---- contacts ------------------------------------------------------------------------------
  /// True when any geom of body `a` touches any geom of body `b` (either order).
  bool bodies_touch(const mjData* d, int a, int b) const {
    for (int i = 0; i < d->ncon; ++i) {
      const int b1 = m_->geom_bodyid[d->contact[i].geom1];
      const int b2 = m_->geom_bodyid[d->contact[i].geom2];
      if ((b1 == a && b2 == b) || (b1 == b && b2 == a)) return true;
    }
    return false;
  }
  /// True when either finger touches object `o`.
  bool gripper_touches(const mjData* d, Object o) const {
    const int b = object_body(o);
    return bodies_touch(d, b, left_finger_body_) || bodies_touch(d, b, right_finger_body_) ||
           bodies_touch(d, b, gripper_body_);
  }
  /// True when both fingers touch object `o` (it is pinched).
  bool grasped(const mjData* d, Object o) const {
    const int b = object_body(o);
    return bodies_touch(d, b, left_finger_body_) && bodies_touch(d, b, right_finger_body_);
  }

  // ---- predicates (LIBERO style) -------------------------------------------------------------
  /// On(a, b): a above b, touching it, horizontal distance below `tolerance`, released.
  bool on(const mjData* d, Object a, Object b, double tolerance = 0.03) const {
    const Vec3 pa = object_pos(d, a), pb = object_pos(d, b);
    return pa.z() > pb.z() + 0.01 && (pa - pb).head<2>().norm() < tolerance &&
           bodies_touch(d, object_body(a), object_body(b)) && !gripper_touches(d, a);
  }
  /// In(a, basket): a's centre inside the basket's inner box, below its rim, released.
  bool in_basket(const mjData* d, Object a) const {
    const Vec3 pb = object_pos(d, Object::Basket);
    const Mat3 Rb = object_rot(d, Object::Basket);
    const Vec3 local = Rb.transpose() * (object_pos(d, a) - pb);
    const double margin = kBasketInnerHalf - 0.005;
    return std::abs(local.x()) < margin && std::abs(local.y()) < margin && local.z() > 0.0 &&
           local.z() < kBasketWallTop && !gripper_touches(d, a);
  }
  /// In(a, drawer): a's centre inside the drawer tray, below its walls, released.
  bool in_drawer(const mjData* d, Object a) const {
    const Vec3 p = object_pos(d, a);
    const Eigen::Vector2d c = drawer_tray_center(d);
    return std::abs(p.x() - c.x()) < 0.075 && std::abs(p.y() - c.y()) < 0.075 && p.z() > 0.025 &&
           p.z() < 0.075 && !gripper_touches(d, a);
  }
  /// Lifted(a): a's centre above kLiftedHeight.
  bool lifted(const mjData* d, Object a) const { return object_pos(d, a).z() > kLiftedHeight; }
  /// At(a, region): a's centre inside `region` and resting on the table (not lifted).
  bool at(const mjData* d, Object a, const Region& region) const {
    const Vec3 p = object_pos(d, a);
    return region.contains(p.x(), p.y()) && p.z() < 0.05;
  }
  bool drawer_open(const mjData* d) const { return drawer_pos(d) > kDrawerOpenThreshold; }
  bool drawer_closed(const mjData* d) const { return drawer_pos(d) < kDrawerClosedThreshold; }
  bool door_open(const mjData* d) const { return door_angle(d) > kDoorOpenThreshold; }
  bool door_closed(const mjData* d) const { return door_angle(d) < kDoorClosedThreshold; }
  /// True while the button is held down past its threshold (the env latches this into the lamp).
  bool button_down(const mjData* d) const { return button_pos(d) < kButtonPressThreshold; }

 private:
  const mjModel* m_;
  int arm_qpos_[kArmDof], arm_dof_[kArmDof];
  int finger_qpos_[2], finger_dof_[2];
  int object_body_[kNumObjects], object_qpos_[kNumObjects], object_dof_[kNumObjects];
  int tcp_site_, gripper_body_, left_finger_body_, right_finger_body_;
  int drawer_body_, drawer_qpos_, drawer_dof_;
  int button_qpos_, button_dof_, button_body_;
  int door_qpos_, door_dof_, door_body_;
  int lamp_geom_;
  int arm_actuator_, finger_actuator_[2];
};

}  // namespace sim
}  // namespace lvla
