// lvla::sim::Env: the xArm7 tabletop environment behind one task.
//
// reset(seed) draws the task's initial state with an lvla::Rng seeded by `seed`, so a seed names
// one episode; step(action) applies a 7-D action in [-1, 1] at 20 Hz (25 physics steps of 2 ms):
// delta TCP position (x 0.05 m), delta axis-angle rotation (x 0.5 rad) and gripper (-1 open,
// +1 close), turned into joint targets by damped-least-squares IK (controller.hpp). Observations
// hold the agentview camera image (and optionally depth and a wrist camera) from the CPU camera
// and the robot state. The environment owns its model, so several Envs can run in parallel.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <mujoco/mujoco.h>

#include "lvla/core/enum_names.hpp"
#include "lvla/core/error.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/sim/camera.hpp"
#include "lvla/sim/controller.hpp"
#include "lvla/sim/model.hpp"
#include "lvla/sim/scene.hpp"
#include "lvla/sim/scenes.hpp"
#include "lvla/sim/tasks.hpp"

namespace lvla {
namespace sim {

/// Control rate (Hz) and physics substeps per control step.
constexpr int kControlHz = 20;
constexpr int kSubsteps = 25;
/// Length of the fixed-size robot state vector of the default layout, StateLayout::Pose (see
/// Observation::state_vector).
constexpr int kStateDim = 16;
/// Length of the state vector of StateLayout::Gripper.
constexpr int kStateDimGripper = 2;

/// \brief What the robot state vector (Observation::state_vector) holds.
///
/// - Pose (16, the default): joint positions (7), finger openings (2), TCP position (3), TCP
///   orientation (4, w x y z).
/// - Gripper (2): the finger openings only. Where the arm is, and so where it stands against the
///   objects, is then in the camera image alone: the policy cannot read the demonstration's path
///   from its proprioception and has to find the arm and the cube in the same picture.
enum class StateLayout { Pose, Gripper };

/// Length of the state vector of `layout` (16 or 2).
inline int state_dim(StateLayout layout) {
  return layout == StateLayout::Gripper ? kStateDimGripper : kStateDim;
}

/// \brief The layout of a state vector of `dim` features (a policy's PolicyConfig::state_dim):
/// 16 is Pose, 2 is Gripper.
/// \throws lvla::Error for any other length.
inline StateLayout state_layout_for_dim(long dim) {
  if (dim == kStateDim) return StateLayout::Pose;
  if (dim == kStateDimGripper) return StateLayout::Gripper;
  throw Error(lvla::detail::cat("state_layout_for_dim: the simulator's state vector has ", kStateDim, " (pose) or ",
                                kStateDimGripper, " (gripper) features, not ", dim,
                                "; was the policy made for another environment?"));
}

inline constexpr EnumName<StateLayout> kStateLayoutNames[] = {{StateLayout::Pose, "pose"},
                                                              {StateLayout::Gripper, "gripper"}};

/// "pose" or "gripper" (the programs' --state values).
inline const char* state_layout_name(StateLayout layout) { return enum_name(kStateLayoutNames, layout, "state layout"); }

/// \brief The layout named by `name`: "pose" or "gripper".
/// \throws lvla::Error for any other name.
inline StateLayout state_layout_from_name(const std::string& name) {
  return enum_from_name(kStateLayoutNames, name, "state layout");
}

/// \brief Options of an Env.
struct EnvOptions {
  int image_height = 64;        ///< camera image height (pixels)
  int image_width = 64;         ///< camera image width (pixels)
  bool render = true;           ///< render cameras at all (off: state-only, e.g. expert evaluation)
  bool wrist_camera = false;    ///< also render the wrist (eye-in-hand) camera
  bool depth = false;           ///< also return agentview depth
  int instruction_variant = 0;  ///< 0 canonical, 1..3 paraphrases
  int max_steps = 0;            ///< step limit; 0 uses the task's
  int render_threads = 1;       ///< OpenMP threads per camera frame (1: serial; see CpuCamera::set_threads)
  /// Initial-state spread (see LayoutSpread): Narrow, LIBERO-like, moves each object by up to
  /// `layout_jitter` from the task's nominal layout; Wide draws it anywhere in the task's regions.
  LayoutSpread layout = LayoutSpread::Narrow;
  double layout_jitter = 0.025; ///< Narrow spread: largest move per axis from the nominal position (m)
  /// How the scripted expert (ScriptedExpert) gets its fingers behind the drawer handle to open
  /// the drawer (DrawerApproach); only the demonstrations change, not the task, its success test
  /// or its step limit.
  DrawerApproach drawer_approach = DrawerApproach::Gap;
  /// What Observation::state_vector holds (Pose: the arm's pose and the fingers; Gripper: the
  /// finger openings only).
  StateLayout state_layout = StateLayout::Pose;
  /// Which scenes the tasks are set in (scenes.hpp): Single, every task on the one tabletop;
  /// Multi, each task in its scene of four (its table, wall, floor, furniture and objects).
  SceneSet scenes = SceneSet::Single;
};

/// \brief One observation. Images are row-major HWC uint8, row 0 at the top.
struct Observation {
  int image_height = 0, image_width = 0;
  std::vector<std::uint8_t> agentview_rgb;  ///< (H, W, 3), empty when rendering is off
  std::vector<float> agentview_depth;       ///< (H, W) metres along the optical axis, if enabled
  std::vector<std::uint8_t> wrist_rgb;      ///< (H, W, 3), if the wrist camera is enabled
  Vec7 joint_pos = Vec7::Zero();            ///< (7) arm joint positions (rad)
  Eigen::Vector2d gripper = Eigen::Vector2d::Zero();  ///< (2) finger openings, each 0..0.042 m
  Vec3 ee_pos = Vec3::Zero();               ///< (3) TCP position (m), world = robot base frame
  Eigen::Vector4d ee_quat = Eigen::Vector4d(1, 0, 0, 0);  ///< (4) TCP orientation, w x y z
  /// The layout state_vector() writes (the env's EnvOptions::state_layout).
  StateLayout state_layout = StateLayout::Pose;

  /// \brief Fixed-size robot state of `state_layout` (StateLayout): joint_pos (7), gripper (2),
  /// ee_pos (3), ee_quat (4); with Gripper only gripper (2).
  Eigen::VectorXf state_vector() const {
    Eigen::VectorXf s(state_dim(state_layout));
    if (state_layout == StateLayout::Gripper) {
      s[0] = static_cast<float>(gripper[0]);
      s[1] = static_cast<float>(gripper[1]);
      return s;
    }
    for (int i = 0; i < 7; ++i) s[i] = static_cast<float>(joint_pos[i]);
    s[7] = static_cast<float>(gripper[0]);
    s[8] = static_cast<float>(gripper[1]);
    for (int i = 0; i < 3; ++i) s[9 + i] = static_cast<float>(ee_pos[i]);
    for (int i = 0; i < 4; ++i) s[12 + i] = static_cast<float>(ee_quat[i]);
    return s;
  }
};

/// \brief Result of one control step.
struct StepResult {
  Observation obs;
  bool success = false;  ///< the task's goal holds now
  bool done = false;     ///< success, or the step limit was reached
  int step = 0;          ///< control steps taken this episode (after this one)
};

/// \brief The box the TCP goal is kept in (m): within the arm's reach, with the fingertips
/// just above the table.
struct Workspace {
  static constexpr double x_min = 0.10, x_max = 0.75;
  static constexpr double y_min = -0.55, y_max = 0.55;
  static constexpr double z_min = 0.012, z_max = 0.50;
};

/// Clamps `g` into the Workspace box, axis by axis (exact: no rounding).
inline void keep_in_workspace(Vec3& g) {
  g.x() = std::max(Workspace::x_min, std::min(Workspace::x_max, g.x()));
  g.y() = std::max(Workspace::y_min, std::min(Workspace::y_max, g.y()));
  g.z() = std::max(Workspace::z_min, std::min(Workspace::z_max, g.z()));
}

/// \brief The TCP goal position that a delta action `a` (its position entries, clipped to
/// [-1, 1]) sets from TCP position `p`: `p + 0.05 a`, kept inside the workspace (x in
/// [0.10, 0.75], y in [-0.55, 0.55], z in [0.012, 0.50] m), as Env::step computes it.
inline Vec3 position_goal(const Vec3& p, const Vec3& a) {
  Vec3 g = p + kActionPosScale * a.cwiseMax(-1.0).cwiseMin(1.0);
  keep_in_workspace(g);
  return g;
}

/// \brief The position entries of the delta action that moves the TCP from `p` toward the goal
/// position `goal`: `(goal - p) / 0.05`, clipped to [-1, 1] (at most 5 cm per step). It inverts
/// position_goal: for a goal within 5 cm of `p` and inside the workspace,
/// `position_goal(p, delta_toward(p, goal))` is `goal` up to rounding.
/// \throws lvla::Error when an entry of `p` or `goal` is not finite.
inline Vec3 delta_toward(const Vec3& p, const Vec3& goal) {
  LVLA_CHECK(p.allFinite() && goal.allFinite(), "delta_toward: the TCP position or the goal is not finite");
  return ((goal - p) / kActionPosScale).cwiseMax(-1.0).cwiseMin(1.0);
}

/// Gain of the waypoint executor: the step covers this fraction of the remaining distance.
constexpr double kWaypointGain = 0.8;
/// Largest position action norm of the waypoint executor (0.3 = 1.5 cm per step): the fastest
/// of the speeds tried (0.25, 0.3, 0.4) at which every expert phase still succeeds; at 0.4 (2 cm
/// per step, the expert's travel speed) the plate pushes fail in 3 and 5 of 10 episodes.
constexpr double kWaypointSpeed = 0.3;

/// \brief The position entries of the action that steers the TCP from `p` toward the waypoint
/// `w` (ActionFrame::Waypoint): `kWaypointGain (w - p) / 0.05`, scaled down to norm
/// kWaypointSpeed when longer. The expert's own steps are the same proportional step with a
/// per-phase speed; executing every phase at this one speed succeeds on every task (tests/sim).
/// \throws lvla::Error when an entry of `p` or `w` is not finite.
inline Vec3 delta_to_waypoint(const Vec3& p, const Vec3& w) {
  LVLA_CHECK(p.allFinite() && w.allFinite(), "delta_to_waypoint: the TCP position or the waypoint is not finite");
  Vec3 dp = kWaypointGain * (w - p) / kActionPosScale;
  const double n = dp.norm();
  if (n > kWaypointSpeed) dp *= kWaypointSpeed / n;
  return dp;
}

/// \brief The environment of one task.
class Env {
 public:
  /// \throws lvla::Error for an unknown task, invalid options, or a model that fails to compile.
  explicit Env(const std::string& task_name, EnvOptions options = {})
      : Env(find_task(task_name), options) {}
  /// Env of the task with registry index `task_id` (see all_tasks()).
  explicit Env(int task_id, EnvOptions options = {}) : Env(find_task(task_id), options) {}

  /// Env of `task` over custom MJCF text (must define the tabletop scene's names).
  Env(const Task& task, EnvOptions options, const std::string& mjcf)
      : task_(task), options_(options), model_(load_model_from_string(mjcf)) {
    init();
  }

  Env(const Task& task, EnvOptions options)
      : task_(task), options_(options), model_(load_task_model(task, options.scenes)) {
    init();
  }

  Env(const Env&) = delete;
  Env& operator=(const Env&) = delete;

  /// \brief Starts the episode named by `seed` and returns its first observation.
  Observation reset(std::uint64_t seed) {
    Rng rng(seed);
    Rng layout_rng = rng.fork(1);
    const Layout lay = options_.layout == LayoutSpread::Wide
                           ? sample_layout(task_.layout, layout_rng)
                           : sample_layout_near(task_.layout, nominal_, options_.layout_jitter, layout_rng);
    mjData* d = data_.get();
    mj_resetData(model_.get(), d);
    for (int i = 0; i < kArmDof; ++i) d->qpos[scene_->arm_qpos_adr(i)] = lay.arm[i];
    for (int f = 0; f < 2; ++f) d->qpos[scene_->finger_qpos_adr(f)] = kFingerStroke;
    for (int o = 0; o < kNumObjects; ++o) {
      const Object obj = static_cast<Object>(o);
      const int a = scene_->object_qpos_adr(obj);
      double z = 0.0;
      if (obj == Object::Plate) z = 0.006;
      else if (obj != Object::Basket) z = (o < 3 && lay.in_basket[o]) ? 0.031 : kCubeHalf;
      d->qpos[a] = lay.x[o];
      d->qpos[a + 1] = lay.y[o];
      d->qpos[a + 2] = z;
      d->qpos[a + 3] = std::cos(0.5 * lay.yaw[o]);
      d->qpos[a + 4] = 0.0;
      d->qpos[a + 5] = 0.0;
      d->qpos[a + 6] = std::sin(0.5 * lay.yaw[o]);
    }
    d->qpos[scene_->drawer_qpos_adr()] = lay.drawer;
    d->qpos[scene_->door_qpos_adr()] = lay.door;
    for (int i = 0; i < kArmDof; ++i) d->ctrl[scene_->arm_actuator(i)] = lay.arm[i];
    for (int f = 0; f < 2; ++f) d->ctrl[scene_->finger_actuator(f)] = kFingerStroke;
    state_ = TaskState{};
    set_lamp(false);
    mj_forward(model_.get(), d);
    // let the objects settle on their supports with the servos holding the arm
    for (int i = 0; i < 50; ++i) physics_substep();
    mj_forward(model_.get(), d);
    steps_ = 0;
    ++episode_;
    return observe();
  }

  /// \brief Applies one 7-D action (values are clipped to [-1, 1]) for one control period.
  /// \throws lvla::Error when the action has the wrong size or a NaN / Inf entry.
  template <class Derived>
  StepResult step(const Eigen::MatrixBase<Derived>& action) {
    LVLA_CHECK(action.size() == 7, "Env::step: action must have 7 entries (dx, dy, dz, rx, ry, rz, grip), got ",
               action.size());
    Eigen::Matrix<double, 7, 1> a;
    for (int i = 0; i < 7; ++i) {
      const double v = static_cast<double>(action(i));
      LVLA_CHECK(std::isfinite(v), "Env::step: action[", i, "] is not finite (", v, ")");
      a[i] = std::max(-1.0, std::min(1.0, v));
    }
    LVLA_CHECK(episode_ > 0, "Env::step: call reset(seed) before step()");
    mjData* d = data_.get();
    const Vec3 p = scene_->tcp_pos(d);
    const Mat3 R = scene_->tcp_rot(d);
    // position_goal(p, a.head<3>()), written out as it was before that function existed: the
    // same expression keeps the floating-point contraction, and so every recorded result, as it was
    Vec3 goal_p = p + kActionPosScale * a.head<3>();
    const Mat3 goal_R = axis_angle_to_matrix(kActionRotScale * Vec3(a.segment<3>(3))) * R;
    keep_in_workspace(goal_p);  // exact, so sharing it with position_goal changes no bit
    const Vec7 q_target = ik_->solve(goal_p, goal_R, scene_->arm_qpos(d));
    for (int i = 0; i < kArmDof; ++i) d->ctrl[scene_->arm_actuator(i)] = q_target[i];
    // the gripper command a sets each finger's target opening continuously, kFingerStroke (1 - a) / 2:
    // near 0 it leaves a gap of about a cube's width, 1 squeezes at the servos' force limit
    const double opening = kFingerStroke * 0.5 * (1.0 - a[6]);
    for (int f = 0; f < 2; ++f) d->ctrl[scene_->finger_actuator(f)] = opening;
    for (int s = 0; s < kSubsteps; ++s) physics_substep();
    update_positions();
    ++steps_;
    StepResult r;
    r.obs = observe();
    r.success = task_.success(*scene_, d, state_);
    r.done = r.success || steps_ >= max_steps();
    r.step = steps_;
    return r;
  }

  /// \brief Whether the task's goal holds in the current state.
  bool success() const { return task_.success(*scene_, data_.get(), state_); }

  /// \brief Renders the current state into a fresh observation (also usable between steps).
  Observation observe() {
    Observation o;
    const mjData* d = data_.get();
    o.joint_pos = scene_->arm_qpos(d);
    o.gripper = scene_->finger_qpos(d);
    o.ee_pos = scene_->tcp_pos(d);
    const Eigen::Quaterniond q(scene_->tcp_rot(d));
    o.ee_quat = Eigen::Vector4d(q.w(), q.x(), q.y(), q.z());
    if (q.w() < 0) o.ee_quat = -o.ee_quat;
    o.state_layout = options_.state_layout;
    if (options_.render) {
      o.image_height = options_.image_height;
      o.image_width = options_.image_width;
      agent_cam_->render(d, frame_, options_.depth, false);
      o.agentview_rgb = frame_.rgb;
      if (options_.depth) o.agentview_depth = frame_.depth;
      if (wrist_cam_) {
        wrist_cam_->render(d, frame_, false, false);
        o.wrist_rgb = frame_.rgb;
      }
    }
    return o;
  }

  /// \brief Renders the agentview camera at any size (e.g. 256x256 for videos).
  CameraFrame render_agentview(int height, int width, bool depth = false) const {
    CpuCamera cam(model_.get(), "agentview", height, width);
    return cam.render(data_.get(), depth, false);
  }

  /// \brief Flat simulator state: time, qpos, qvel, act, lamp latch.
  std::vector<double> get_state() const {
    const mjModel* m = model_.get();
    const mjData* d = data_.get();
    std::vector<double> s;
    s.reserve(2 + m->nq + m->nv + m->na);
    s.push_back(d->time);
    s.insert(s.end(), d->qpos, d->qpos + m->nq);
    s.insert(s.end(), d->qvel, d->qvel + m->nv);
    s.insert(s.end(), d->act, d->act + m->na);
    s.push_back(state_.lamp_on ? 1.0 : 0.0);
    return s;
  }

  /// Length of get_state().
  int state_size() const { return 2 + model_->nq + model_->nv + model_->na; }

  /// \brief Restores a state from get_state() (LIBERO-style stored initial states). Controls
  /// are set to hold the restored pose.
  /// \throws lvla::Error when the size does not match.
  void set_state(const std::vector<double>& s) {
    const mjModel* m = model_.get();
    mjData* d = data_.get();
    LVLA_CHECK(static_cast<int>(s.size()) == state_size(), "Env::set_state: expected ", state_size(),
               " values, got ", s.size());
    for (std::size_t i = 0; i < s.size(); ++i)
      LVLA_CHECK(std::isfinite(s[i]), "Env::set_state: value ", i, " is ", s[i],
                 " (a state from get_state() is always finite)");
    std::size_t k = 0;
    d->time = s[k++];
    for (int i = 0; i < m->nq; ++i) d->qpos[i] = s[k++];
    for (int i = 0; i < m->nv; ++i) d->qvel[i] = s[k++];
    for (int i = 0; i < m->na; ++i) d->act[i] = s[k++];
    state_.lamp_on = s[k++] > 0.5;
    set_lamp(state_.lamp_on);
    for (int i = 0; i < kArmDof; ++i) d->ctrl[scene_->arm_actuator(i)] = d->qpos[scene_->arm_qpos_adr(i)];
    for (int f = 0; f < 2; ++f) d->ctrl[scene_->finger_actuator(f)] = d->qpos[scene_->finger_qpos_adr(f)];
    mj_forward(m, d);
    steps_ = 0;
    if (episode_ == 0) episode_ = 1;
  }

  const Task& task() const { return task_; }
  /// The instruction selected by EnvOptions::instruction_variant.
  const std::string& instruction() const { return task_.instruction_variant(options_.instruction_variant); }
  const EnvOptions& options() const { return options_; }
  int max_steps() const { return options_.max_steps > 0 ? options_.max_steps : task_.max_steps; }
  /// Control steps taken in this episode.
  int steps() const { return steps_; }
  /// Number of reset() calls so far (experts use it to notice a new episode).
  std::uint64_t episode() const { return episode_; }
  const mjModel* model() const { return model_.get(); }
  const mjData* data() const { return data_.get(); }
  const Scene& scene() const { return *scene_; }
  const TaskState& task_state() const { return state_; }
  IkSolver& ik() { return *ik_; }

 private:
  void init() {
    LVLA_CHECK(options_.image_height >= 1 && options_.image_height <= 4096 && options_.image_width >= 1 &&
                   options_.image_width <= 4096,
               "EnvOptions: image size must be in [1, 4096], got ", options_.image_height, " x ",
               options_.image_width);
    LVLA_CHECK(options_.max_steps >= 0, "EnvOptions: max_steps must be >= 0, got ", options_.max_steps);
    LVLA_CHECK(options_.render_threads >= 1 && options_.render_threads <= 256,
               "EnvOptions: render_threads must be in [1, 256], got ", options_.render_threads);
    (void)task_.instruction_variant(options_.instruction_variant);  // validates the variant
    LVLA_CHECK(std::isfinite(options_.layout_jitter) && options_.layout_jitter >= 0.0 && options_.layout_jitter <= 0.2,
               "EnvOptions: layout_jitter must be in [0, 0.2] m, got ", options_.layout_jitter);
    nominal_ = nominal_layout(task_);
    data_ = make_data(model_.get());
    scene_ = std::make_unique<Scene>(model_.get());
    ik_ = std::make_unique<IkSolver>(model_.get());
    lamp_off_rgba_[0] = model_->geom_rgba[4 * scene_->lamp_geom()];
    lamp_off_rgba_[1] = model_->geom_rgba[4 * scene_->lamp_geom() + 1];
    lamp_off_rgba_[2] = model_->geom_rgba[4 * scene_->lamp_geom() + 2];
    if (options_.render) {
      agent_cam_ = std::make_unique<CpuCamera>(model_.get(), "agentview", options_.image_height, options_.image_width);
      agent_cam_->set_threads(options_.render_threads);
      if (options_.wrist_camera) {
        wrist_cam_ = std::make_unique<CpuCamera>(model_.get(), "wrist", options_.image_height, options_.image_width);
        wrist_cam_->set_threads(options_.render_threads);
      }
    }
    robot_dofs_.clear();
    for (int i = 0; i < kArmDof; ++i) robot_dofs_.push_back(scene_->arm_dof_adr(i));
    for (int f = 0; f < 2; ++f) robot_dofs_.push_back(scene_->finger_dof_adr(f));
  }

  // One 2 ms physics step with hand-made gravity compensation of the robot.
  void physics_substep() {
    const mjModel* m = model_.get();
    mjData* d = data_.get();
    mj_step1(m, d);
    for (int dof : robot_dofs_) d->qfrc_applied[dof] = d->qfrc_bias[dof];
    mj_step2(m, d);
    if (!state_.lamp_on && scene_->button_down(d)) {
      state_.lamp_on = true;
      set_lamp(true);
    }
  }

  // Positions, orientations, cameras and contacts of the state the last substep integrated to:
  // what observations, predicates and experts read. The velocity, actuation and constraint
  // stages of a full mj_forward are skipped; the next substep's mj_step1 / mj_step2 recompute
  // them anyway, so fields such as qacc or efc_force keep the last substep's values.
  void update_positions() {
    const mjModel* m = model_.get();
    mjData* d = data_.get();
    mj_kinematics(m, d);
    mj_comPos(m, d);
    mj_camlight(m, d);
    mj_collision(m, d);
  }

  void set_lamp(bool on) {
    float* rgba = model_->geom_rgba + 4 * scene_->lamp_geom();
    if (on) {
      rgba[0] = 1.0f; rgba[1] = 0.9f; rgba[2] = 0.2f;
    } else {
      rgba[0] = lamp_off_rgba_[0]; rgba[1] = lamp_off_rgba_[1]; rgba[2] = lamp_off_rgba_[2];
    }
  }

  Task task_;
  EnvOptions options_;
  Layout nominal_;  // the task's nominal layout (centre of the Narrow spread)
  ModelPtr model_;
  DataPtr data_;
  std::unique_ptr<Scene> scene_;
  std::unique_ptr<IkSolver> ik_;
  std::unique_ptr<CpuCamera> agent_cam_, wrist_cam_;
  CameraFrame frame_;
  std::vector<int> robot_dofs_;
  TaskState state_;
  float lamp_off_rgba_[3] = {0.35f, 0.35f, 0.3f};
  int steps_ = 0;
  std::uint64_t episode_ = 0;
};

/// \brief The scripted expert of an Env's task: `act(env)` gives the next action.
///
/// It restarts its plan whenever the env starts a new episode. Deterministic: the same episode
/// gives the same actions.
class ScriptedExpert {
 public:
  ScriptedExpert() = default;

  /// \brief Next 7-D action in [-1, 1] for the env's current state.
  Eigen::Matrix<double, 7, 1> act(const Env& env) {
    LVLA_CHECK(env.episode() > 0, "ScriptedExpert::act: the env has not been reset");
    if (env.episode() != episode_ || &env != env_) {
      runner_ = PlanRunner(with_drawer_approach(env.task().expert_plan(), env.options().drawer_approach));
      episode_ = env.episode();
      env_ = &env;
    }
    const Scene& s = env.scene();
    const mjData* d = env.data();
    const Mat3 R = s.tcp_rot(d);
    const ExpertView view{s, d, env.task_state(), s.tcp_pos(d), R, tool_yaw(R)};
    return runner_.act(view);
  }

  /// Name of the running phase (for logs).
  std::string phase_name() const { return runner_.phase_name(); }
  /// True once the plan has run through.
  bool finished() const { return runner_.finished(); }
  /// World TCP position the last act() steered toward (PlanRunner::last_target).
  const Vec3& waypoint() const { return runner_.last_target(); }

 private:
  PlanRunner runner_;
  std::uint64_t episode_ = 0;
  const Env* env_ = nullptr;
};

}  // namespace sim
}  // namespace lvla
