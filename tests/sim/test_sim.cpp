// Tests of lvla::sim: model, kinematics, IK, camera, tasks, experts, determinism, datasets and
// invalid input. Kept small (few seeds, small images) so the whole file runs in well under a
// minute on two cores.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <limits>
#include <algorithm>
#include <set>
#include <string>
#include <vector>

#include "lvla/eval/closed_loop.hpp"
#include "lvla/sim/sim.hpp"

using namespace lvla::sim;

namespace {

// Runs the scripted expert from `seed`; returns (success, steps).
std::pair<bool, int> run_expert(Env& env, std::uint64_t seed) {
  env.reset(seed);
  ScriptedExpert expert;
  StepResult r;
  do {
    r = env.step(expert.act(env));
  } while (!r.done);
  return {r.success, r.step};
}

EnvOptions state_only() {
  EnvOptions o;
  o.render = false;
  return o;
}

// Index of qpos entry `adr` inside Env::get_state() (time comes first).
std::size_t qpos_in_state(int adr) { return 1 + static_cast<std::size_t>(adr); }

std::string temp_path(const std::string& name) { return "/tmp/lvla_sim_test_" + std::to_string(::getpid()) + "_" + name; }

}  // namespace

TEST_CASE("the embedded xArm7 scene compiles with the expected structure", "[sim]") {
  ModelPtr m = load_xarm7_tabletop();
  REQUIRE(m);
  CHECK(m->nu == 9);
  CHECK(m->opt.timestep == Approx(0.002));
  CHECK(m->opt.cone == mjCONE_ELLIPTIC);
  Scene scene(m.get());
  for (const char* j : {"joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7"})
    CHECK(mj_name2id(m.get(), mjOBJ_JOINT, j) >= 0);
  // published joint limits of joints 2, 4 and 6
  const int j2 = mj_name2id(m.get(), mjOBJ_JOINT, "joint2");
  const int j4 = mj_name2id(m.get(), mjOBJ_JOINT, "joint4");
  const int j6 = mj_name2id(m.get(), mjOBJ_JOINT, "joint6");
  CHECK(m->jnt_range[2 * j2] == Approx(-2.059));
  CHECK(m->jnt_range[2 * j2 + 1] == Approx(2.0944));
  CHECK(m->jnt_range[2 * j4] == Approx(-0.19198));
  CHECK(m->jnt_range[2 * j4 + 1] == Approx(3.927));
  CHECK(m->jnt_range[2 * j6] == Approx(-1.69297));
  CHECK(m->jnt_range[2 * j6 + 1] == Approx(3.14159));
}

TEST_CASE("forward kinematics matches the published home and zero poses", "[sim]") {
  ModelPtr m = load_xarm7_tabletop();
  IkSolver ik(m.get());
  Vec3 p;
  Mat3 R;
  ik.forward(home_joint_pos(), p, R);
  CHECK(p.x() == Approx(0.400).margin(0.003));
  CHECK(p.y() == Approx(0.0).margin(0.003));
  CHECK(p.z() == Approx(0.348).margin(0.003));
  CHECK(R(2, 2) == Approx(-1.0).margin(1e-3));  // pointing straight down
  ik.forward(Vec7::Zero(), p, R);
  CHECK(p.x() == Approx(0.206).margin(0.003));
  CHECK(p.y() == Approx(0.0).margin(0.003));
  CHECK(p.z() == Approx(0.069).margin(0.003));
}

TEST_CASE("damped-least-squares IK reaches targets across the workspace", "[sim]") {
  ModelPtr m = load_xarm7_tabletop();
  IkOptions opt;
  opt.max_iterations = 200;
  IkSolver ik(m.get(), opt);
  lvla::Rng rng(7);
  for (int k = 0; k < 20; ++k) {
    const Vec3 target(rng.uniform(0.28, 0.55), rng.uniform(-0.25, 0.25), rng.uniform(0.03, 0.30));
    const Mat3 rot = tool_down_rotation(rng.uniform(-0.7, 0.7));
    double residual = 1.0;
    const Vec7 q = ik.solve(target, rot, home_joint_pos(), &residual);
    Vec3 p;
    Mat3 R;
    ik.forward(q, p, R);
    INFO("target " << target.transpose());
    CHECK(residual < 1e-3);
    CHECK((p - target).norm() < 1e-3);
    CHECK(matrix_to_axis_angle(rot * R.transpose()).norm() < 5e-3);
  }
}

TEST_CASE("a delta action moves the tool centre point the commanded way", "[sim]") {
  Env env("press_button", state_only());
  const Observation o0 = env.reset(3);
  Eigen::Matrix<double, 7, 1> a = Eigen::Matrix<double, 7, 1>::Zero();
  a[0] = 0.5;  // +x
  a[6] = -1.0;
  StepResult r;
  // 10 steps command 0.25 m in total; the servos lag (goal = current pose + delta), so expect
  // a fifth of it
  for (int i = 0; i < 10; ++i) r = env.step(a);
  CHECK(r.obs.ee_pos.x() - o0.ee_pos.x() > 0.05);
  CHECK(std::abs(r.obs.ee_pos.y() - o0.ee_pos.y()) < 0.02);
  CHECK(std::abs(r.obs.ee_pos.z() - o0.ee_pos.z()) < 0.02);
  // zero action: the arm holds still (gravity compensation + servos)
  a.setZero();
  a[6] = -1.0;
  for (int i = 0; i < 5; ++i) env.step(a);
  const Vec3 before = env.scene().tcp_pos(env.data());
  for (int i = 0; i < 10; ++i) env.step(a);
  CHECK((env.scene().tcp_pos(env.data()) - before).norm() < 0.005);
}

TEST_CASE("the CPU camera agrees with mj_ray and sees an object's colour where it is", "[sim]") {
  EnvOptions o;
  o.image_height = 48;
  o.image_width = 64;
  o.depth = true;
  Env env("pick_up_red_cube", o);
  const Observation obs = env.reset(5);
  REQUIRE(obs.agentview_rgb.size() == 48u * 64u * 3u);
  REQUIRE(obs.agentview_depth.size() == 48u * 64u);

  CpuCamera cam(env.model(), "agentview", 48, 64);
  const CameraFrame f = cam.render(env.data(), true, true);
  std::vector<int> ids;
  std::vector<double> dist;
  render_camera_ref(env.model(), env.data(), "agentview", 48, 64, ids, dist);
  int agree = 0;
  for (std::size_t i = 0; i < ids.size(); ++i) agree += ids[i] == f.geom_id[i];
  CHECK(agree >= static_cast<int>(0.99 * ids.size()));
  CHECK(f.rgb == obs.agentview_rgb);

  // project the red cube's centre into the image and check the pixel is red
  const int cam_id = cam.camera_id();
  const mjData* d = env.data();
  const Vec3 c = env.scene().object_pos(d, Object::RedCube);
  const Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> R(d->cam_xmat + 9 * cam_id);
  const Vec3 local = R.transpose() * (c - Eigen::Map<const Vec3>(d->cam_xpos + 3 * cam_id));
  const double focal = 0.5 * 48 / std::tan(0.5 * env.model()->cam_fovy[cam_id] * M_PI / 180.0);
  const int col = static_cast<int>(std::floor(focal * local.x() / -local.z() + 32));
  const int row = static_cast<int>(std::floor(24 - focal * local.y() / -local.z()));
  REQUIRE(row >= 0);
  REQUIRE(row < 48);
  REQUIRE(col >= 0);
  REQUIRE(col < 64);
  const std::uint8_t* px = &obs.agentview_rgb[3 * (static_cast<std::size_t>(row) * 64 + col)];
  INFO("pixel " << int(px[0]) << " " << int(px[1]) << " " << int(px[2]));
  CHECK(px[0] > 100);
  CHECK(px[0] > 2 * px[1]);
  CHECK(px[0] > 2 * px[2]);
  // depth there is about the distance from the camera to the cube along the optical axis
  CHECK(obs.agentview_depth[static_cast<std::size_t>(row) * 64 + col] == Approx(-local.z()).margin(0.04));
}

TEST_CASE("the culled camera draws exactly what testing every geom at every pixel draws", "[sim]") {
  // a state with the drawer and door open and the arm low over the table (thin boxes seen at
  // an angle, geoms near the image border)
  Env env("open_drawer_and_put_blue_cube_in", state_only());
  env.reset(8);
  ScriptedExpert expert;
  for (int i = 0; i < 70; ++i) env.step(expert.act(env));
  const mjModel* m = env.model();
  const mjData* d = env.data();
  for (const char* name : {"agentview", "wrist"}) {
    const int H = 40, W = 56;
    CpuCamera cam(m, name, H, W);
    const CameraFrame f = cam.render(d, true, true);
    std::vector<double> local;
    lvla::sim::detail::camera_local_rays(H, W, m->cam_fovy[cam.camera_id()], local);
    const double* cp = d->cam_xpos + 3 * cam.camera_id();
    const double* cR = d->cam_xmat + 9 * cam.camera_id();
    int same = 0;
    for (int i = 0; i < H * W; ++i) {
      const double* l = &local[3 * static_cast<std::size_t>(i)];
      double w[3];
      for (int r = 0; r < 3; ++r) w[r] = cR[3 * r] * l[0] + cR[3 * r + 1] * l[1] + cR[3 * r + 2] * l[2];
      double best = std::numeric_limits<double>::infinity();
      int id = -1;
      for (int g = 0; g < m->ngeom; ++g) {
        if (m->geom_rgba[4 * g + 3] <= 0.0f || m->geom_group[g] >= 3) continue;
        const double t = mju_rayGeom(d->geom_xpos + 3 * g, d->geom_xmat + 9 * g, m->geom_size + 3 * g, cp, w,
                                     m->geom_type[g]);
        if (t >= 0 && t < best) {
          best = t;
          id = g;
        }
      }
      same += id == f.geom_id[static_cast<std::size_t>(i)];
    }
    INFO("camera " << name);
    CHECK(same == H * W);
    // rows in parallel (when built with OpenMP) give the same frame
    CpuCamera par(m, name, H, W);
    par.set_threads(2);
    const CameraFrame fp = par.render(d, true, true);
    CHECK(fp.rgb == f.rgb);
    CHECK(fp.geom_id == f.geom_id);
  }
}

TEST_CASE("cubes start at rest on the table (no spurious table contact at reset)", "[sim]") {
  // seed 4 of this task once launched the blue cube: MuJoCo 2.2.2's box-box test between the
  // table slab and a yawed cube reported a contact 0.8 m deep; the table now collides as a plane
  for (const char* task : {"open_drawer_and_put_blue_cube_in", "stack_green_on_red", "put_red_cube_in_basket"})
  for (LayoutSpread spread : {LayoutSpread::Wide, LayoutSpread::Narrow}) {
    EnvOptions o = state_only();
    o.layout = spread;
    Env env(task, o);
    for (std::uint64_t seed = 0; seed < 12; ++seed) {
      env.reset(seed);
      for (Object o : {Object::RedCube, Object::GreenCube, Object::BlueCube}) {
        INFO("task " << task << " " << layout_spread_name(spread) << " seed " << seed << " " << object_name(o));
        CHECK(env.scene().object_pos(env.data(), o).z() == Approx(kCubeHalf).margin(0.002));
      }
      for (int i = 0; i < env.data()->ncon; ++i) CHECK(env.data()->contact[i].dist > -0.01);
    }
  }
}

TEST_CASE("after a step, positions and contacts are those of the new state", "[sim]") {
  Env env("pick_up_red_cube", state_only());
  env.reset(3);
  ScriptedExpert expert;
  for (int i = 0; i < 45; ++i) env.step(expert.act(env));  // about when the fingers close
  DataPtr copy = make_data(env.model());
  mj_copyData(copy.get(), env.model(), env.data());
  mj_forward(env.model(), copy.get());
  const Scene& s = env.scene();
  CHECK((s.tcp_pos(copy.get()) - s.tcp_pos(env.data())).norm() < 1e-12);
  CHECK((s.object_pos(copy.get(), Object::RedCube) - s.object_pos(env.data(), Object::RedCube)).norm() < 1e-12);
  CHECK(copy->ncon == env.data()->ncon);
  CHECK(s.grasped(copy.get(), Object::RedCube) == s.grasped(env.data(), Object::RedCube));
  const int cam = mj_name2id(env.model(), mjOBJ_CAMERA, "wrist");
  for (int k = 0; k < 3; ++k) CHECK(copy->cam_xpos[3 * cam + k] == Approx(env.data()->cam_xpos[3 * cam + k]).margin(1e-12));
}

TEST_CASE("a pick that follows the drawer phase travels above the cabinet", "[sim]") {
  // seed 8: the blue cube lies beside the cabinet; travelling at 12 cm the pads caught on the
  // cabinet top and the episode failed (a seed of the wide spread)
  EnvOptions o = state_only();
  o.layout = LayoutSpread::Wide;
  Env env("open_drawer_and_put_blue_cube_in", o);
  const auto res = run_expert(env, 8);
  CHECK(res.first);
}

TEST_CASE("the wrist camera renders an image of the requested size", "[sim]") {
  EnvOptions o;
  o.image_height = 24;
  o.image_width = 32;
  o.wrist_camera = true;
  Env env("open_drawer", o);
  const Observation obs = env.reset(1);
  CHECK(obs.wrist_rgb.size() == 24u * 32u * 3u);
  CHECK(obs.state_vector().size() == kStateDim);
  CHECK(obs.ee_quat.norm() == Approx(1.0));
}

TEST_CASE("the state layouts: the pose one holds the arm's pose and the fingers, the gripper one the fingers alone", "[sim]") {
  CHECK(state_dim(StateLayout::Pose) == kStateDim);
  CHECK(state_dim(StateLayout::Gripper) == kStateDimGripper);
  CHECK(state_layout_for_dim(16) == StateLayout::Pose);
  CHECK(state_layout_for_dim(2) == StateLayout::Gripper);
  CHECK_THROWS_AS(state_layout_for_dim(17), lvla::Error);
  // no other length names a layout, and the message names the two that do
  for (long dim : {3L, 28L})
    CHECK_THROWS_WITH(state_layout_for_dim(dim), Catch::Contains("16 (pose) or 2 (gripper)"));
  for (StateLayout l : {StateLayout::Pose, StateLayout::Gripper})
    CHECK(state_layout_from_name(state_layout_name(l)) == l);
  CHECK_THROWS_AS(state_layout_from_name("joint_velocity"), lvla::Error);
  for (const char* name : {"velocity", "gripper_height"})
    CHECK_THROWS_WITH(state_layout_from_name(name), Catch::Contains("(pose, gripper)"));

  EnvOptions pose = state_only();
  Env ep("pick_up_red_cube", pose);
  Observation op = ep.reset(5);
  REQUIRE(op.state_vector().size() == kStateDim);
  Eigen::Matrix<double, 7, 1> a = Eigen::Matrix<double, 7, 1>::Zero();
  a[0] = 0.6;   // 3 cm per step away from the robot
  a[6] = 1.0;   // and close the fingers
  for (int k = 0; k < 3; ++k) op = ep.step(a).obs;
  const Eigen::VectorXf sp = op.state_vector();
  // the gripper layout: the finger openings alone
  Observation og = op;
  og.state_layout = StateLayout::Gripper;
  const Eigen::VectorXf sg = og.state_vector();
  REQUIRE(sg.size() == kStateDimGripper);
  CHECK(sg[0] == sp[7]);
  CHECK(sg[1] == sp[8]);
}

TEST_CASE("goal positions and the deltas toward them invert each other", "[sim]") {
  const Vec3 p(0.40, -0.05, 0.20);
  // inside the workspace and within 5 cm: the round trip returns the delta and the goal
  const Vec3 a(0.4, -0.3, 0.9);
  const Vec3 g = position_goal(p, a);
  CHECK((g - (p + 0.05 * a)).norm() < 1e-15);
  CHECK((delta_toward(p, g) - a).norm() < 1e-12);
  CHECK((position_goal(p, delta_toward(p, g)) - g).norm() < 1e-15);
  // a delta outside [-1, 1] is clipped to 5 cm, as Env::step clips it
  CHECK((position_goal(p, Vec3(3.0, -2.0, 0.0)) - (p + Vec3(0.05, -0.05, 0.0))).norm() < 1e-15);
  // a goal farther than 5 cm is approached at 5 cm per step, entry by entry
  CHECK((delta_toward(p, p + Vec3(0.20, -0.01, -0.30)) - Vec3(1.0, -0.2, -1.0)).norm() < 1e-12);
  // the workspace bounds hold the goal above the table and inside the reach
  CHECK(position_goal(Vec3(0.40, 0.0, 0.03), Vec3(0, 0, -1)).z() == 0.012);
  CHECK(position_goal(Vec3(0.74, 0.0, 0.20), Vec3(1, 0, 0)).x() == 0.75);
  CHECK_THROWS_AS(delta_toward(p, Vec3(std::nan(""), 0, 0)), lvla::Error);
}

TEST_CASE("an episode driven by the expert's goal positions is the expert's episode", "[sim]") {
  // The absolute action frame of the pipeline (PolicyConfig::action_frame): each expert delta is
  // stored as the goal it sets, and executed as the delta toward that goal from where the TCP
  // is. With the goals of the expert's own episode the replay is that episode.
  for (const char* task : {"stack_green_on_red", "put_red_cube_in_drawer_and_close"}) {
    INFO(task);
    Env env(task, state_only());
    env.reset(5);
    ScriptedExpert expert;
    std::vector<Eigen::Matrix<double, 7, 1>> goals;
    std::vector<Vec3> tcp;
    StepResult r;
    Observation obs = env.observe();
    do {
      const Eigen::Matrix<double, 7, 1> a = expert.act(env);
      Eigen::Matrix<double, 7, 1> goal = a;
      goal.head<3>() = position_goal(obs.ee_pos, a.head<3>());
      goals.push_back(goal);
      r = env.step(a);
      obs = r.obs;
      tcp.push_back(obs.ee_pos);
    } while (!r.done);
    REQUIRE(r.success);
    env.reset(5);
    obs = env.observe();
    StepResult q;
    for (std::size_t t = 0; t < goals.size(); ++t) {
      Eigen::Matrix<double, 7, 1> a = goals[t];
      a.head<3>() = delta_toward(obs.ee_pos, a.head<3>());
      q = env.step(a);
      obs = q.obs;
      REQUIRE((obs.ee_pos - tcp[t]).norm() < 1e-6);
    }
    CHECK(q.success);
    CHECK(q.done);
  }
}

TEST_CASE("the waypoint executor steps toward the waypoint at a bounded speed", "[sim]") {
  const Vec3 p(0.40, -0.05, 0.20);
  // near the waypoint: the proportional step, kWaypointGain of the remaining distance
  const Vec3 w = p + Vec3(0.004, -0.002, 0.001);
  CHECK((delta_to_waypoint(p, w) - kWaypointGain * (w - p) / kActionPosScale).norm() < 1e-12);
  CHECK(delta_to_waypoint(p, p).norm() == 0.0);
  // far from it: the same direction, scaled to kWaypointSpeed
  const Vec3 far = p + Vec3(0.20, 0.10, -0.15);
  const Vec3 a = delta_to_waypoint(p, far);
  CHECK(a.norm() == Approx(kWaypointSpeed));
  CHECK(a.normalized().dot((far - p).normalized()) == Approx(1.0));
  CHECK_THROWS_AS(delta_to_waypoint(p, Vec3(0, std::nan(""), 0)), lvla::Error);
  CHECK_THROWS_AS(delta_to_waypoint(Vec3(0, 0, std::numeric_limits<double>::infinity()), p), lvla::Error);
}

TEST_CASE("the expert's waypoints executed by the waypoint executor solve every task", "[sim]") {
  // The waypoint action frame (PolicyConfig::action_frame): the demonstrations store where the
  // expert's running phase steers and are executed by delta_to_waypoint at one speed for every
  // phase. That must leave each task solvable: every task of the registry, two layouts each.
  for (const Task& t : all_tasks()) {
    INFO(t.name);
    Env env(t.name, state_only());
    for (std::uint64_t seed : {3u, 4u}) {
      env.reset(seed);
      ScriptedExpert expert;
      StepResult r;
      Observation obs = env.observe();
      do {
        Eigen::Matrix<double, 7, 1> a = expert.act(env);
        REQUIRE(expert.waypoint().allFinite());
        a.head<3>() = delta_to_waypoint(obs.ee_pos, expert.waypoint());
        r = env.step(a);
        obs = r.obs;
      } while (!r.done);
      CHECK(r.success);
      CHECK(r.step < env.max_steps());
    }
  }
}

TEST_CASE("the plan runner's waypoint is the phase's target, then the TCP it holds", "[sim]") {
  // (Every task succeeds before its plan runs out, so the episodes above never reach the hold.)
  Env env("open_drawer", state_only());
  env.reset(1);
  const Vec3 target(0.30, 0.10, 0.20);
  Plan plan{detail::phase("one step", [target](const ExpertView&) { return detail::make_target(target, 0.0, 1.0); },
                          0.001, 1)};
  PlanRunner runner(plan);
  const Mat3 R = env.scene().tcp_rot(env.data());
  const Vec3 tcp = env.scene().tcp_pos(env.data());
  const ExpertView view{env.scene(), env.data(), env.task_state(), tcp, R, tool_yaw(R)};
  CHECK(runner.last_target().norm() == 0.0);
  runner.act(view);
  CHECK((runner.last_target() - target).norm() == 0.0);
  CHECK(!runner.finished());
  const Eigen::Matrix<double, 7, 1> hold = runner.act(view);  // the one step is spent: the plan is done
  CHECK(runner.finished());
  CHECK((runner.last_target() - tcp).norm() == 0.0);
  CHECK(hold.head<6>().norm() == 0.0);
}

TEST_CASE("the same seed gives an identical episode", "[sim]") {
  EnvOptions o;
  o.image_height = 16;
  o.image_width = 16;
  Env a("stack_green_on_red", o), b("stack_green_on_red", o);
  a.reset(42);
  b.reset(42);
  ScriptedExpert ea, eb;
  for (int i = 0; i < 30; ++i) {
    const StepResult ra = a.step(ea.act(a));
    const StepResult rb = b.step(eb.act(b));
    REQUIRE(ra.obs.agentview_rgb == rb.obs.agentview_rgb);
  }
  CHECK(a.get_state() == b.get_state());
  b.reset(43);
  a.reset(42);
  CHECK(a.get_state() != b.get_state());
}

TEST_CASE("task suites have at least ten tasks each with three paraphrases", "[sim]") {
  const auto lifelong = task_names(TaskSuite::Lifelong);
  const auto pretrain = task_names(TaskSuite::Pretrain);
  CHECK(lifelong.size() >= 10);
  CHECK(pretrain.size() >= 10);
  std::set<std::string> names, instructions;
  for (const Task& t : all_tasks()) {
    names.insert(t.name);
    instructions.insert(t.instruction);
    CHECK(t.paraphrases.size() >= 3);
    for (std::size_t v = 0; v <= t.paraphrases.size(); ++v) CHECK(!t.instruction_variant(static_cast<int>(v)).empty());
  }
  CHECK(names.size() == all_tasks().size());
  CHECK(instructions.size() == all_tasks().size());
  EnvOptions o = state_only();
  o.instruction_variant = 2;
  Env env("open_door", o);
  CHECK(env.instruction() == find_task("open_door").paraphrases[1]);
}

TEST_CASE("success predicates are true and false where they must be", "[sim]") {
  Env env("stack_green_on_red", state_only());
  env.reset(11);
  const Scene& s = env.scene();
  CHECK_FALSE(env.success());
  CHECK_FALSE(s.on(env.data(), Object::GreenCube, Object::RedCube));
  CHECK_FALSE(s.lifted(env.data(), Object::RedCube));
  CHECK(s.drawer_closed(env.data()));
  CHECK_FALSE(s.drawer_open(env.data()));
  CHECK(s.door_closed(env.data()));
  CHECK_FALSE(env.task_state().lamp_on);

  // put the green cube on the red one and let it settle
  std::vector<double> st = env.get_state();
  const Vec3 red = s.object_pos(env.data(), Object::RedCube);
  const int g = s.object_qpos_adr(Object::GreenCube);
  st[qpos_in_state(g)] = red.x();
  st[qpos_in_state(g) + 1] = red.y();
  st[qpos_in_state(g) + 2] = red.z() + 2 * kCubeHalf + 0.001;
  const Eigen::Quaterniond qr(s.object_rot(env.data(), Object::RedCube));
  st[qpos_in_state(g) + 3] = qr.w();
  st[qpos_in_state(g) + 4] = qr.x();
  st[qpos_in_state(g) + 5] = qr.y();
  st[qpos_in_state(g) + 6] = qr.z();
  env.set_state(st);
  Eigen::Matrix<double, 7, 1> hold = Eigen::Matrix<double, 7, 1>::Zero();
  hold[6] = -1;
  env.step(hold);
  CHECK(s.on(env.data(), Object::GreenCube, Object::RedCube));
  CHECK_FALSE(s.on(env.data(), Object::RedCube, Object::GreenCube));
  CHECK(env.success());

  // drawer and door by their joint positions
  st = env.get_state();
  st[qpos_in_state(s.drawer_qpos_adr())] = 0.14;
  st[qpos_in_state(s.door_qpos_adr())] = 1.3;
  env.set_state(st);
  CHECK(s.drawer_open(env.data()));
  CHECK_FALSE(s.drawer_closed(env.data()));
  CHECK(s.door_open(env.data()));
  CHECK_FALSE(s.door_closed(env.data()));

  // a cube dropped into the basket is In(basket); one on the table is not
  Env env2("put_red_cube_in_basket", state_only());
  env2.reset(4);
  const Scene& s2 = env2.scene();
  CHECK_FALSE(s2.in_basket(env2.data(), Object::RedCube));
  st = env2.get_state();
  const Vec3 basket = s2.object_pos(env2.data(), Object::Basket);
  const int r = s2.object_qpos_adr(Object::RedCube);
  st[qpos_in_state(r)] = basket.x();
  st[qpos_in_state(r) + 1] = basket.y();
  st[qpos_in_state(r) + 2] = basket.z() + 0.04;
  env2.set_state(st);
  for (int i = 0; i < 3; ++i) env2.step(hold);
  CHECK(s2.in_basket(env2.data(), Object::RedCube));
  CHECK(env2.success());
  CHECK_FALSE(s2.in_basket(env2.data(), Object::BlueCube));
}

TEST_CASE("every scripted expert succeeds on fixed seeds", "[sim]") {
  for (const Task& t : all_tasks())
  for (LayoutSpread spread : {LayoutSpread::Narrow, LayoutSpread::Wide}) {
    EnvOptions o = state_only();
    o.layout = spread;
    Env env(t, o);
    for (std::uint64_t seed : {1000u, 1001u}) {
      const auto res = run_expert(env, seed);
      INFO("task " << t.name << " " << layout_spread_name(spread) << ", seed " << seed << " steps " << res.second);
      CHECK(res.first);
      CHECK(res.second <= t.max_steps);
    }
  }
}

TEST_CASE("the multi-scene suite: every task in one of four scenes, each with its own table, wall, furniture and objects",
          "[sim][scenes]") {
  const auto& styles = multi_scene_styles();
  REQUIRE(styles.size() == 4);
  std::set<std::string> names;
  for (const SceneStyle& st : styles) names.insert(st.name);
  CHECK(names.size() == 4);
  // every task of both suites is in exactly one scene; each scene holds lifelong and pretraining tasks
  for (const Task& t : all_tasks()) {
    int in = 0;
    for (const SceneStyle& st : styles) in += static_cast<int>(std::count(st.tasks.begin(), st.tasks.end(), t.name));
    INFO("task " << t.name);
    CHECK(in == 1);
  }
  for (const SceneStyle& st : styles) {
    int lifelong = 0, pretrain = 0;
    for (const std::string& name : st.tasks) (find_task(name).suite == TaskSuite::Lifelong ? lifelong : pretrain) += 1;
    INFO("scene " << st.name);
    CHECK(lifelong >= 2);
    CHECK(pretrain >= 2);
  }
  CHECK_THROWS_WITH(multi_scene_of("fly_to_the_moon"), Catch::Contains("in none of"));
  CHECK(scene_set_from_name("multi") == SceneSet::Multi);
  CHECK_THROWS_WITH(scene_set_from_name("mars"), Catch::Contains("single, multi"));
  // the scenes look different: the mean colour of the first task's first frame, pairwise far apart
  std::vector<Eigen::Vector3d> means;
  for (const SceneStyle& st : styles) {
    EnvOptions o;
    o.image_height = o.image_width = 32;
    o.scenes = SceneSet::Multi;
    Env env(st.tasks.front(), o);
    const Observation obs = env.reset(2);
    Eigen::Vector3d m = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < obs.agentview_rgb.size(); i += 3)
      for (int k = 0; k < 3; ++k) m[k] += obs.agentview_rgb[i + k] / (32.0 * 32.0);
    means.push_back(m);
  }
  for (std::size_t a = 0; a < means.size(); ++a)
    for (std::size_t b = a + 1; b < means.size(); ++b) {
      INFO(styles[a].name << " vs " << styles[b].name << ": mean colours " << means[a].transpose() << " and "
           << means[b].transpose());
      CHECK((means[a] - means[b]).norm() > 25.0);
    }
}

TEST_CASE("in its scene a task's expert succeeds; what the scene does not hold draws nothing, touches nothing and stays put",
          "[sim][scenes]") {
  for (const SceneStyle& st : multi_scene_styles())
    for (const std::string& name : st.tasks) {
      const Task& t = find_task(name);
      EnvOptions o;
      o.image_height = o.image_width = 32;
      o.scenes = SceneSet::Multi;
      Env env(t, o);
      const mjModel* m = env.model();
      // the bodies of what the scene leaves out (furniture subtrees and free objects)
      std::vector<int> absent_roots;
      if (!st.cabinet) absent_roots.push_back(mj_name2id(m, mjOBJ_BODY, "cabinet"));
      if (!st.button) absent_roots.push_back(mj_name2id(m, mjOBJ_BODY, "button_base"));
      if (!st.door) absent_roots.push_back(mj_name2id(m, mjOBJ_BODY, "door_frame"));
      std::vector<Object> absent_objects;
      for (int k = 0; k < kNumObjects; ++k)
        if (!st.objects[static_cast<std::size_t>(k)]) {
          absent_objects.push_back(static_cast<Object>(k));
          absent_roots.push_back(env.scene().object_body(static_cast<Object>(k)));
        }
      auto absent = [&](int body) {
        for (int b = body; b > 0; b = m->body_parentid[b])
          if (std::find(absent_roots.begin(), absent_roots.end(), b) != absent_roots.end()) return true;
        return false;
      };
      for (std::uint64_t seed : {1000u, 1001u}) {
        env.reset(seed);
        INFO("scene " << st.name << ", task " << name << ", seed " << seed);
        CHECK_FALSE(env.success());
        CpuCamera cam(m, "agentview", 32, 32);
        const CameraFrame f = cam.render(env.data(), false, true);
        int drawn = 0;
        for (int g : f.geom_id) drawn += g >= 0 && absent(m->geom_bodyid[g]) ? 1 : 0;
        CHECK(drawn == 0);
        std::vector<Vec3> start;
        for (Object ob : absent_objects) start.push_back(env.scene().object_pos(env.data(), ob));
        ScriptedExpert expert;
        StepResult r;
        int touching = 0;
        do {
          r = env.step(expert.act(env));
          const mjData* d = env.data();
          for (int c = 0; c < d->ncon; ++c)
            touching += absent(m->geom_bodyid[d->contact[c].geom1]) || absent(m->geom_bodyid[d->contact[c].geom2]);
        } while (!r.done);
        CHECK(r.success);
        CHECK(touching == 0);
        for (std::size_t k = 0; k < absent_objects.size(); ++k)
          CHECK((env.scene().object_pos(env.data(), absent_objects[k]) - start[k]).norm() < 1e-3);
      }
    }
  // the single scene is the tabletop as it was: no wall, no floor
  Env single("open_door", state_only());
  CHECK(mj_name2id(single.model(), mjOBJ_GEOM, "backdrop") < 0);
}

TEST_CASE("the contact drawer approach opens the drawer, replaces only the opening's phases and tolerates x error", "[sim]") {
  // every phase of every task's plan names the primitive that built it
  int opening_tasks = 0;
  for (const Task& t : all_tasks()) {
    const Plan built = t.expert_plan();
    bool opens = false;
    for (const Phase& p : built) {
      INFO("task " << t.name << " phase " << p.name);
      CHECK_FALSE(p.primitive.empty());
      opens = opens || p.primitive == "open_drawer";
    }
    // Gap leaves the plan as built; Contact rebuilds the opening and keeps the rest in order
    const Plan gap = with_drawer_approach(built, DrawerApproach::Gap);
    const Plan contact = with_drawer_approach(built, DrawerApproach::Contact);
    REQUIRE(gap.size() == built.size());
    for (std::size_t i = 0; i < built.size(); ++i) CHECK(gap[i].name == built[i].name);
    std::vector<std::string> rest_built, rest_contact;
    for (const Phase& p : built)
      if (p.primitive != "open_drawer") rest_built.push_back(p.name);
    bool enters = false;
    for (const Phase& p : contact) {
      if (p.primitive != "open_drawer") rest_contact.push_back(p.name);
      else enters = enters || p.name == "enter";
    }
    CHECK(rest_contact == rest_built);
    CHECK(enters == opens);
    CHECK(contact.size() == built.size() + (opens ? 1u : 0u));  // the entry phase
    if (!opens) continue;
    ++opening_tasks;
    for (LayoutSpread spread : {LayoutSpread::Narrow, LayoutSpread::Wide}) {
      EnvOptions o = state_only();
      o.layout = spread;
      o.drawer_approach = DrawerApproach::Contact;
      Env env(t, o);
      for (std::uint64_t seed : {1000u, 1001u}) {
        const auto res = run_expert(env, seed);
        INFO("task " << t.name << " " << layout_spread_name(spread) << ", contact drawer approach, seed " << seed
                     << " steps " << res.second);
        CHECK(res.first);
        CHECK(res.second <= t.max_steps);
      }
    }
  }
  CHECK(opening_tasks == 2);  // open_drawer and open_drawer_and_put_blue_cube_in

  // with every x aim 2 cm too far, the gap approach comes down on the drawer front; the contact
  // approach is stopped by the front and comes down behind the bar all the same
  Env env("open_drawer", state_only());
  auto run = [&env](Plan plan, std::uint64_t seed) {
    env.reset(seed);
    PlanRunner runner(std::move(plan));
    StepResult r;
    do {
      const Scene& sc = env.scene();
      const Mat3 R = sc.tcp_rot(env.data());
      r = env.step(runner.act(ExpertView{sc, env.data(), env.task_state(), sc.tcp_pos(env.data()), R, tool_yaw(R)}));
    } while (!r.done);
    return r.success;
  };
  for (std::uint64_t seed : {0u, 1u}) {
    INFO("seed " << seed);
    CHECK(run(plan_open_drawer(DrawerApproach::Gap, 0.0), seed));
    CHECK_FALSE(run(plan_open_drawer(DrawerApproach::Gap, 0.02), seed));
    CHECK(run(plan_open_drawer(DrawerApproach::Contact, 0.02), seed));
    CHECK(run(plan_open_drawer(DrawerApproach::Contact, -0.02), seed));
  }
  CHECK(std::string(drawer_approach_name(drawer_approach_from_name("contact"))) == "contact");
  CHECK_THROWS_AS(drawer_approach_from_name("hook"), lvla::Error);
}

TEST_CASE("the expert's travel arrives at full speed and hands over within 1.2 cm", "[sim]") {
  // Over the pick's approach of a pick-and-place: how many steps move the TCP by less than
  // 1.5 cm (the saturated step is 2 cm), and the largest distance to the target where the
  // approach hands over to the descent (the cube's top centre at the carry height).
  struct Travel {
    int slow_steps = 0;
    double end_miss = 0;
  };
  auto measure = [](std::uint64_t seed) {
    Env env("put_red_cube_in_basket", state_only());
    env.reset(seed);
    ScriptedExpert expert;
    Travel tr;
    std::string prev;
    StepResult r;
    do {
      const Vec3 cube = env.scene().object_pos(env.data(), Object::RedCube);
      const Vec3 tcp = env.scene().tcp_pos(env.data());
      const Eigen::Matrix<double, 7, 1> a = expert.act(env);
      const std::string phase = expert.phase_name();
      if (phase == "approach" && a.head<3>().norm() * kActionPosScale < 0.015) ++tr.slow_steps;
      if (prev == "approach" && phase == "descend")
        tr.end_miss = std::max(tr.end_miss, (tcp - Vec3(cube.x(), cube.y(), kCarryHeight)).norm());
      prev = phase;
      r = env.step(a);
    } while (!r.done);
    CHECK(r.success);
    return tr;
  };
  for (std::uint64_t seed : {3u, 4u, 5u}) {
    const Travel fast = measure(seed);
    INFO("seed " << seed << ": slow approach steps " << fast.slow_steps << ", miss at the hand-over " << fast.end_miss);
    CHECK(fast.slow_steps <= 2);
    CHECK(fast.end_miss > 0.005);
    CHECK(fast.end_miss < 0.012);
  }
  // a pick-and-place marks two travel phases at the carry height
  const Plan built = find_task("stack_green_on_red").expert_plan();
  int travel = 0;
  for (std::size_t i = 0; i < built.size(); ++i) travel += built[i].travel;
  CHECK(travel == 2);  // the pick's approach and the place's carry
}

TEST_CASE("narrow layouts jitter each object around the task's fixed nominal layout", "[sim]") {
  const Object movable[] = {Object::RedCube, Object::GreenCube, Object::BlueCube, Object::Plate, Object::Basket};
  for (const char* name : {"put_red_cube_in_basket", "push_plate_to_front", "stack_red_on_blue"}) {
    const Task& task = find_task(name);
    const Layout nominal = nominal_layout(task);
    // the nominal layout is a function of the task's name alone
    const Layout again = nominal_layout(task);
    for (int i = 0; i < kNumObjects; ++i) {
      CHECK(again.x[i] == nominal.x[i]);
      CHECK(again.y[i] == nominal.y[i]);
    }
    EnvOptions narrow = state_only();
    EnvOptions wide = state_only();
    wide.layout = LayoutSpread::Wide;
    Env en(task, narrow), ew(task, wide);
    double narrow_max = 0, wide_max = 0, narrow_moved = 0;
    for (std::uint64_t seed = 0; seed < 20; ++seed) {
      en.reset(seed);
      ew.reset(seed);
      for (Object o : movable) {
        const int i = static_cast<int>(o);
        if (i <= static_cast<int>(Object::BlueCube) && task.layout.cube_in_basket[i]) continue;
        const Vec3 pn = en.scene().object_pos(en.data(), o), pw = ew.scene().object_pos(ew.data(), o);
        const double dn = std::max(std::abs(pn.x() - nominal.x[i]), std::abs(pn.y() - nominal.y[i]));
        const double dw = std::max(std::abs(pw.x() - nominal.x[i]), std::abs(pw.y() - nominal.y[i]));
        narrow_max = std::max(narrow_max, dn);
        wide_max = std::max(wide_max, dw);
        narrow_moved += dn / 20;
      }
    }
    INFO(name << ": narrow max " << narrow_max << ", wide max " << wide_max);
    CHECK(narrow_max <= narrow.layout_jitter + 1e-3);  // objects settle by less than a millimetre
    CHECK(narrow_moved > 0.005);                       // the episodes do differ
    CHECK(wide_max > 3 * narrow.layout_jitter);
  }
  // zero jitter: every episode starts from the nominal positions
  const Task& task = find_task("stack_green_on_red");
  const Layout nominal = nominal_layout(task);
  lvla::Rng rng(5);
  const Layout lay = sample_layout_near(task.layout, nominal, 0.0, rng);
  for (int i = 0; i < kNumObjects; ++i) {
    CHECK(lay.x[i] == nominal.x[i]);
    CHECK(lay.y[i] == nominal.y[i]);
  }
  CHECK_THROWS_WITH(sample_layout_near(task.layout, nominal, -0.01, rng), Catch::Contains("jitter"));
  CHECK(layout_spread_from_name("wide") == LayoutSpread::Wide);
  CHECK_THROWS_WITH(layout_spread_from_name("tight"), Catch::Contains("narrow, wide"));
}

TEST_CASE("the gripper command sets the finger opening continuously", "[sim]") {
  // press_button: no object between the fingers, so each finger settles at its target opening,
  // kFingerStroke (1 - command) / 2 = 0.021 (1 - command) m, within the servo's error
  for (const double cmd : {0.3, 0.0, -0.5}) {
    Env env("press_button", state_only());
    env.reset(4);
    Eigen::Matrix<double, 7, 1> a = Eigen::Matrix<double, 7, 1>::Zero();
    a[6] = cmd;
    StepResult r;
    for (int i = 0; i < 20; ++i) r = env.step(a);
    const double want = 0.021 * (1.0 - cmd);
    INFO("command " << cmd);
    CHECK(std::abs(r.obs.gripper[0] - want) < 0.002);
    CHECK(std::abs(r.obs.gripper[1] - want) < 0.002);
  }
}

TEST_CASE("pressing the button latches the lamp", "[sim]") {
  Env env("press_button", state_only());
  const auto res = run_expert(env, 2);
  CHECK(res.first);
  CHECK(env.task_state().lamp_on);
  const int lamp = env.scene().lamp_geom();
  CHECK(env.model()->geom_rgba[4 * lamp] == Approx(1.0f));
  env.reset(2);
  CHECK_FALSE(env.task_state().lamp_on);
}

TEST_CASE("demonstrations round-trip through the HDF5 file layout", "[sim][io]") {
  EnvOptions o;
  o.image_height = 16;
  o.image_width = 16;
  Env env("press_button", o);
  DemoDataset ds;
  ds.instruction = env.instruction();
  ds.env_args = R"({"task":"press_button"})";
  bool ok = false;
  ds.demos.push_back(collect_expert_demo(env, 1, &ok));
  CHECK(ok);
  ds.demos.push_back(collect_expert_demo(env, 2, &ok));
  CHECK(ok);
  const std::string path = temp_path("demos.hdf5");
  write_demo_dataset(path, ds);
  const DemoDataset back = read_demo_dataset(path);
  std::remove(path.c_str());
  CHECK(back.instruction == "press the button");
  CHECK(back.env_args == ds.env_args);
  REQUIRE(back.demos.size() == 2);
  for (int i = 0; i < 2; ++i) {
    const Demo& a = ds.demos[static_cast<std::size_t>(i)];
    const Demo& b = back.demos[static_cast<std::size_t>(i)];
    CHECK(b.num_samples() == a.num_samples());
    CHECK(b.actions == a.actions);
    CHECK(b.lowdim.at("joint_states") == a.lowdim.at("joint_states"));
    CHECK(b.lowdim.at("ee_states").cols() == 6);
    CHECK(b.images.at("agentview_rgb").data == a.images.at("agentview_rgb").data);
    CHECK(b.images.at("agentview_rgb").height == 16);
    CHECK(b.states == a.states);
    CHECK(b.rewards.back() == 1.0);
    CHECK(b.dones.back() == 1.0);
  }
  // a recorded episode replays: restoring its first state and applying its actions succeeds
  Env replay("press_button", state_only());
  replay.reset(1);
  const Demo& d0 = ds.demos[0];
  replay.set_state(std::vector<double>(d0.states.row(0).data(), d0.states.row(0).data() + d0.states.cols()));
  StepResult r;
  for (int k = 0; k < d0.num_samples(); ++k) r = replay.step(d0.actions.row(k).transpose());
  CHECK(r.success);
}

TEST_CASE("the reader accepts LIBERO-format files (float32, variable-length strings)", "[sim][io]") {
  const std::string path = temp_path("libero.hdf5");
  {
    const hid_t f = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    const hid_t data = H5Gcreate2(f, "data", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    // h5py writes str attributes as variable-length UTF-8 strings
    const hid_t st = H5Tcopy(H5T_C_S1);
    H5Tset_size(st, H5T_VARIABLE);
    H5Tset_cset(st, H5T_CSET_UTF8);
    const hid_t scalar = H5Screate(H5S_SCALAR);
    const char* info = R"({"problem_name": "libero_10", "language_instruction": "turn on the stove"})";
    const hid_t attr = H5Acreate2(data, "problem_info", st, scalar, H5P_DEFAULT, H5P_DEFAULT);
    H5Awrite(attr, st, &info);
    H5Aclose(attr);
    const hid_t demo = H5Gcreate2(data, "demo_0", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const hid_t obs = H5Gcreate2(demo, "obs", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const hsize_t adims[2] = {3, 7};
    float actions[21];
    for (int i = 0; i < 21; ++i) actions[i] = 0.1f * i;
    hid_t sp = H5Screate_simple(2, adims, nullptr);
    hid_t ds = H5Dcreate2(demo, "actions", H5T_IEEE_F32LE, sp, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    H5Dwrite(ds, H5T_NATIVE_FLOAT, H5S_ALL, H5S_ALL, H5P_DEFAULT, actions);
    H5Dclose(ds);
    H5Sclose(sp);
    const hsize_t idims[4] = {3, 4, 4, 3};
    std::vector<std::uint8_t> px(3 * 4 * 4 * 3, 200);
    sp = H5Screate_simple(4, idims, nullptr);
    ds = H5Dcreate2(obs, "agentview_rgb", H5T_STD_U8LE, sp, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    H5Dwrite(ds, H5T_NATIVE_UINT8, H5S_ALL, H5S_ALL, H5P_DEFAULT, px.data());
    H5Dclose(ds);
    H5Sclose(sp);
    const hsize_t gdims[2] = {3, 2};
    float grip[6] = {0, 1, 2, 3, 4, 5};
    sp = H5Screate_simple(2, gdims, nullptr);
    ds = H5Dcreate2(obs, "gripper_states", H5T_IEEE_F32LE, sp, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    H5Dwrite(ds, H5T_NATIVE_FLOAT, H5S_ALL, H5S_ALL, H5P_DEFAULT, grip);
    H5Dclose(ds);
    H5Sclose(sp);
    H5Sclose(scalar);
    H5Tclose(st);
    H5Gclose(obs);
    H5Gclose(demo);
    H5Gclose(data);
    H5Fclose(f);
  }
  const DemoDataset d = read_demo_dataset(path);
  std::remove(path.c_str());
  CHECK(d.instruction == "turn on the stove");
  REQUIRE(d.demos.size() == 1);
  CHECK(d.demos[0].num_samples() == 3);
  CHECK(d.demos[0].actions(2, 6) == Approx(2.0));
  CHECK(d.demos[0].images.at("agentview_rgb").width == 4);
  CHECK(d.demos[0].lowdim.at("gripper_states")(2, 1) == Approx(5.0));
}

TEST_CASE("bad dataset files give clear errors", "[sim][io][bad-input]") {
  CHECK_THROWS_WITH(read_demo_dataset("/nonexistent/dir/x.hdf5"), Catch::Contains("cannot open"));
  const std::string text = temp_path("not_hdf5.hdf5");
  { std::ofstream(text) << "hello"; }
  CHECK_THROWS_WITH(read_demo_dataset(text), Catch::Contains("not an HDF5 file"));
  std::remove(text.c_str());

  // actions of the wrong width
  DemoDataset ds;
  ds.instruction = "x";
  Demo demo;
  demo.actions = lvla::Mat<double>::Zero(4, 7);
  ds.demos.push_back(demo);
  const std::string path = temp_path("bad.hdf5");
  write_demo_dataset(path, ds);
  {
    const hid_t f = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    H5Ldelete(f, "data/demo_0/actions", H5P_DEFAULT);
    const hsize_t dims[2] = {4, 6};
    const hid_t sp = H5Screate_simple(2, dims, nullptr);
    const hid_t d = H5Dcreate2(f, "data/demo_0/actions", H5T_IEEE_F64LE, sp, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    std::vector<double> z(24, 0.0);
    H5Dwrite(d, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, z.data());
    H5Dclose(d);
    H5Sclose(sp);
    H5Fclose(f);
  }
  CHECK_THROWS_WITH(read_demo_dataset(path), Catch::Contains("actions must be (N, 7)"));
  // obs arrays must have one row per step
  ds.demos[0].lowdim["joint_states"] = lvla::Mat<double>::Zero(3, 7);
  CHECK_THROWS_WITH(write_demo_dataset(path, ds), Catch::Contains("expected 4"));
  std::remove(path.c_str());
  CHECK_THROWS_AS(write_demo_dataset("/nonexistent/dir/x.hdf5", DemoDataset{}), lvla::Error);
}

TEST_CASE("crafted dataset files are refused before anything is read or allocated", "[sim][io][bad-input]") {
  DemoDataset ds;
  ds.instruction = "x";
  Demo demo;
  demo.actions = lvla::Mat<double>::Zero(2, 7);
  ds.demos.push_back(demo);
  const std::string path = temp_path("crafted.hdf5");
  // each case edits a valid file with libhdf5, then reads it back
  auto crafted = [&](const std::function<void(hid_t)>& edit) {
    write_demo_dataset(path, ds);
    const hid_t f = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    REQUIRE(f >= 0);
    edit(f);
    H5Fclose(f);
  };
  auto dataset = [](hid_t f, const char* name, hid_t type, std::vector<hsize_t> dims) {
    const hid_t sp = H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr);
    const hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
    std::vector<hsize_t> chunk(dims.size(), 1);  // chunked: nothing is allocated in the file
    H5Pset_chunk(dcpl, static_cast<int>(chunk.size()), chunk.data());
    const hid_t d = H5Dcreate2(f, name, type, sp, H5P_DEFAULT, dcpl, H5P_DEFAULT);
    REQUIRE(d >= 0);
    H5Dclose(d);
    H5Pclose(dcpl);
    H5Sclose(sp);
  };
  // an array of strings where one string is expected (formerly written past a one-string buffer)
  for (bool variable : {false, true}) {
    crafted([&](hid_t f) {
      const hid_t data = H5Gopen2(f, "data", H5P_DEFAULT);
      H5Adelete(data, "problem_info");
      const hid_t st = H5Tcopy(H5T_C_S1);
      H5Tset_size(st, variable ? H5T_VARIABLE : 64);
      const hsize_t n = 40;
      const hid_t sp = H5Screate_simple(1, &n, nullptr);
      const hid_t a = H5Acreate2(data, "problem_info", st, sp, H5P_DEFAULT, H5P_DEFAULT);
      std::vector<char> fixed(64 * n, 'a');
      std::vector<const char*> ptrs(n, "{}");
      H5Awrite(a, st, variable ? static_cast<const void*>(ptrs.data()) : fixed.data());
      H5Aclose(a);
      H5Sclose(sp);
      H5Tclose(st);
      H5Gclose(data);
    });
    INFO("variable-length " << variable);
    CHECK_THROWS_WITH(read_demo_dataset(path), Catch::Contains("must be one string"));
  }
  // shapes that would allocate terabytes, declared by a file of a few kilobytes
  crafted([&](hid_t f) { dataset(f, "data/demo_0/obs/wide", H5T_IEEE_F64LE, {2, 1u << 20}); });
  CHECK_THROWS_WITH(read_demo_dataset(path), Catch::Contains("wide") && Catch::Contains("columns (limit"));
  crafted([&](hid_t f) { dataset(f, "data/demo_0/obs/agentview_rgb", H5T_STD_U8LE, {2, 40000, 4000, 3}); });
  CHECK_THROWS_WITH(read_demo_dataset(path), Catch::Contains("pixels a side"));
  DemoReadLimits small;
  small.max_array_bytes = 1000;
  crafted([&](hid_t f) { dataset(f, "data/demo_0/obs/agentview_rgb", H5T_STD_U8LE, {2, 20, 20, 3}); });
  CHECK_THROWS_WITH(read_demo_dataset(path, small), Catch::Contains("max_array_bytes"));
  // non-finite observations
  crafted([&](hid_t f) {
    const hsize_t dims[2] = {2, 3};
    const hid_t sp = H5Screate_simple(2, dims, nullptr);
    const hid_t d = H5Dcreate2(f, "data/demo_0/obs/joint_states", H5T_IEEE_F64LE, sp, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const double v[6] = {0, 1, std::nan(""), 3, 4, 5};
    H5Dwrite(d, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, v);
    H5Dclose(d);
    H5Sclose(sp);
  });
  CHECK_THROWS_WITH(read_demo_dataset(path), Catch::Contains("joint_states") && Catch::Contains("NaN"));
  std::remove(path.c_str());
}

TEST_CASE("PNG frames are written atomically", "[sim][io]") {
  std::vector<std::uint8_t> px(8 * 6 * 3, 128);
  const std::string path = temp_path("frame.png");
  write_png(path, px.data(), 6, 8);
  std::ifstream in(path, std::ios::binary);
  char sig[8] = {0};
  in.read(sig, 8);
  CHECK(std::string(sig + 1, 3) == "PNG");
  std::remove(path.c_str());
  CHECK_THROWS_AS(write_png("/nonexistent/dir/f.png", px.data(), 6, 8), lvla::Error);
  CHECK(frame_file_name(12) == "frame_00012.png");
}

TEST_CASE("invalid task names, actions, options and models raise lvla::Error", "[sim][bad-input]") {
  CHECK_THROWS_WITH(Env("fly_to_the_moon"), Catch::Contains("unknown sim task") && Catch::Contains("open_drawer"));
  CHECK_THROWS_AS(Env(999), lvla::Error);
  Env env("open_door", state_only());
  Eigen::VectorXd six = Eigen::VectorXd::Zero(6);
  CHECK_THROWS_WITH(env.step(six), Catch::Contains("reset") || Catch::Contains("7 entries"));
  env.reset(0);
  CHECK_THROWS_WITH(env.step(six), Catch::Contains("7 entries"));
  Eigen::VectorXd nan = Eigen::VectorXd::Zero(7);
  nan[2] = std::nan("");
  CHECK_THROWS_WITH(env.step(nan), Catch::Contains("not finite"));
  EnvOptions bad;
  bad.image_height = 0;
  CHECK_THROWS_WITH(Env("open_door", bad), Catch::Contains("image size"));
  EnvOptions badv;
  badv.instruction_variant = 9;
  CHECK_THROWS_WITH(Env("open_door", badv), Catch::Contains("instruction variant"));
  CHECK_THROWS_WITH(load_model_from_string("<mujoco><worldbody><geom type='box'/></worldbody>"),
                    Catch::Contains("MJCF failed to compile"));
  CHECK_THROWS_WITH(load_model_from_string("<mujoco><worldbody><body><joint type='hinge' range='1 0' limited='true'/><geom size='0.1'/></body></worldbody></mujoco>"),
                    Catch::Contains("MJCF failed to compile"));
  CHECK_THROWS_WITH(Env(find_task("open_door"), EnvOptions{}, "<mujoco/>"), Catch::Contains("no joint named"));
  CHECK_THROWS_AS(env.set_state({1.0, 2.0}), lvla::Error);
  {
    std::vector<double> st = env.get_state();
    st[3] = std::nan("");  // a joint position: NaN would reach mj_forward and every later step
    CHECK_THROWS_WITH(env.set_state(st), Catch::Contains("value 3"));
  }
  CHECK_THROWS_AS(CpuCamera(env.model(), "no_such_camera", 8, 8), lvla::Error);
  CpuCamera cam(env.model(), "agentview", 8, 8);
  CHECK_THROWS_WITH(cam.set_threads(0), Catch::Contains("threads"));
  EnvOptions badt;
  badt.render_threads = 0;
  CHECK_THROWS_WITH(Env("open_door", badt), Catch::Contains("render_threads"));
  EnvOptions badj;
  badj.layout_jitter = 0.5;
  CHECK_THROWS_WITH(Env("open_door", badj), Catch::Contains("layout_jitter"));
}

TEST_CASE("batched closed-loop evaluation: each episode's actions are those it takes alone", "[sim][eval]") {
  using namespace lvla::eval;
  // a small random policy on the simulator's shapes: its actions wander, so the episodes'
  // trajectories (not only their outcomes) tell whether any bit of an action changed
  lvla::PolicyConfig pc;
  pc.image_size = 16;
  pc.patch = 8;
  pc.max_text_tokens = 8;
  pc.state_dim = state_dim(StateLayout::Gripper);
  pc.action_dim = 7;
  pc.horizon = 4;
  pc.width = 32;
  pc.heads = 2;
  pc.prefix_layers = 1;
  pc.decoder_layers = 1;
  pc.mlp_hidden = 48;
  pc.adapter.kind = lvla::AdapterKind::DualLora;
  pc.adapter.lora.rank = 2;
  pc.adapter.gate_projection_dim = 4;
  const std::string task = task_names(TaskSuite::Lifelong)[0];
  const lvla::WordTokenizer vocab = lvla::WordTokenizer::build({find_task(task).instruction});
  lvla::VlaPolicy<float> policy(pc, vocab, 5);
  lvla::Rng init(6);
  for (auto& g : policy.params().groups()) init.fill_normal(g.value, 0.3);
  EnvOptions eo;
  eo.image_height = eo.image_width = 16;
  eo.state_layout = StateLayout::Gripper;
  eo.max_steps = 40;
  const std::vector<std::uint64_t> seeds{11, 12, 13, 14, 15};
  struct Restore {
    ~Restore() { lvla::set_num_threads(1); }
  } restore;
  // the policy's chunks, logging every query's state and image into its episode's trace
  auto logged_chunks = [&](lvla::PolicyWorkspace<float>& ws, std::vector<std::vector<double>>& trace) -> BatchChunkFn {
    const BatchChunkFn chunks = policy_chunks(policy, ws);
    return [chunks, &trace](const std::vector<ChunkRequest>& req) {
      for (const ChunkRequest& r : req) {
        std::vector<double>& t = trace[r.episode];
        t.insert(t.end(), r.state.data(), r.state.data() + r.state.size());
        for (int i = 0; i < 16 * 16 * 3; ++i) t.push_back(r.images[i]);
      }
      return chunks(req);
    };
  };
  // with_hook: the whole simulation state after every step (a hook keeps stepping on this
  // thread); without: the observation of every query (the episodes then step on the threads)
  auto run = [&](int batch, double ensemble, int threads, bool with_hook) {
    lvla::set_num_threads(threads);
    std::vector<std::vector<double>> trace(seeds.size());
    EvalOptions opt;
    opt.replan = 3;
    opt.batch = batch;
    opt.ensemble = ensemble;
    opt.sampler_seed = 9;
    std::vector<int> steps(seeds.size(), 0);
    if (with_hook)
      opt.hook = [&](const Env& env, std::size_t e, int step) {
        CHECK(step == steps[e]++);
        const std::vector<double> st = env.get_state();
        trace[e].insert(trace[e].end(), st.begin(), st.end());
      };
    lvla::PolicyWorkspace<float> ws;
    const BatchChunkFn logged = logged_chunks(ws, trace);
    const std::vector<bool> ok = evaluate_episodes(logged, task, seeds, eo, opt);
    REQUIRE(ok.size() == seeds.size());
    if (with_hook)
      for (int n : steps) CHECK(n == 40);  // every episode ran to its step limit, each step hooked
    return std::make_pair(ok, trace);
  };
  for (const double ensemble : {std::nan(""), 0.5})
    for (const bool with_hook : {true, false}) {
      const auto alone = run(1, ensemble, 1, with_hook);
      CHECK(alone.second[0] != alone.second[1]);  // the episodes differ
      for (int batch : {2, 5, 16})
        for (int threads : {1, 2}) {
          INFO("batch " << batch << ", ensemble " << ensemble << ", threads " << threads << ", hook " << with_hook);
          const auto together = run(batch, ensemble, threads, with_hook);
          CHECK(together.first == alone.first);
          CHECK(together.second == alone.second);  // bit for bit, every step (query) of every episode
        }
    }
  {
    // episodes of several tasks in one pool: each outcome and trace as when its task runs alone
    const std::string task2 = task_names(TaskSuite::Lifelong)[2];
    std::vector<EpisodeSpec> mixed;
    for (std::uint64_t s : {11, 12, 13}) mixed.push_back({task, s});
    for (std::uint64_t s : {21, 22}) mixed.push_back({task2, s});
    mixed.push_back({task, 14});
    auto run_specs = [&](const std::vector<EpisodeSpec>& specs, int batch, int threads) {
      lvla::set_num_threads(threads);
      std::vector<std::vector<double>> trace(specs.size());
      EvalOptions opt;
      opt.replan = 3;
      opt.batch = batch;
      opt.sampler_seed = 9;
      lvla::PolicyWorkspace<float> ws;
      const BatchChunkFn logged = logged_chunks(ws, trace);
      const std::vector<bool> ok = evaluate_episodes(logged, specs, eo, opt);
      REQUIRE(ok.size() == specs.size());
      return std::make_pair(ok, trace);
    };
    std::vector<bool> alone_ok;
    std::vector<std::vector<double>> alone_trace;
    for (const EpisodeSpec& e : mixed) {
      const auto one = run_specs({e}, 1, 1);
      alone_ok.push_back(one.first[0]);
      alone_trace.push_back(one.second[0]);
    }
    CHECK(alone_trace[0] != alone_trace[3]);  // another task from another seed
    for (int batch : {1, 4, 16})
      for (int threads : {1, 2}) {
        INFO("mixed tasks, batch " << batch << ", threads " << threads);
        const auto together = run_specs(mixed, batch, threads);
        CHECK(together.first == alone_ok);
        CHECK(together.second == alone_trace);
      }
    lvla::PolicyWorkspace<float> ws;
    CHECK_THROWS_WITH(evaluate_episodes(policy_chunks(policy, ws), std::vector<EpisodeSpec>{{"no_such_task", 1}}, eo,
                                        EvalOptions{}),
                      Catch::Contains("no_such_task"));
    CHECK(evaluate_episodes(policy_chunks(policy, ws), std::vector<EpisodeSpec>{}, eo, EvalOptions{}).empty());
  }
  // episodes draw distinct samplers; bad settings and policies are refused
  CHECK(episode_sampler_seed(9, 11) != episode_sampler_seed(10, 11));
  CHECK(episode_sampler_seed(9, 11) != episode_sampler_seed(9, 12));
  lvla::PolicyWorkspace<float> ws;
  EvalOptions bad;
  bad.batch = 0;
  CHECK_THROWS_WITH(evaluate_episodes(policy_chunks(policy, ws), task, seeds, eo, bad), Catch::Contains("batch must be > 0"));
  bad = EvalOptions{};
  bad.replan = 0;
  CHECK_THROWS_WITH(evaluate_episodes(policy_chunks(policy, ws), task, seeds, eo, bad), Catch::Contains("replan must be > 0"));
  // the ensemble's decay: TemporalEnsemble's range, either sign (m < 0 trusts the oldest chunk)
  for (const double m : {50.5, -51.0, std::numeric_limits<double>::infinity()}) {
    bad = EvalOptions{};
    bad.ensemble = m;
    CHECK_THROWS_WITH(evaluate_episodes(policy_chunks(policy, ws), task, seeds, eo, bad), Catch::Contains("[-50, 50]"));
  }
  // an environment whose images are not the policy's: refused, not read past their end
  EnvOptions larger = eo, wrist = eo;
  larger.image_height = larger.image_width = 32;
  wrist.wrist_camera = true;
  for (const EnvOptions& e : {larger, wrist})
    CHECK_THROWS_WITH(evaluate_episodes(policy_chunks(policy, ws), task, seeds, e, EvalOptions{}),
                      Catch::Contains("bytes of camera images, the policy reads 768"));
  EvalOptions oldest_first;
  oldest_first.ensemble = -0.5;
  CHECK_NOTHROW(evaluate_episodes(policy_chunks(policy, ws), task, std::vector<std::uint64_t>{11}, eo, oldest_first));
  const BatchChunkFn short_chunks = [](const std::vector<ChunkRequest>& req) {
    return std::vector<lvla::Mat<float>>(req.size(), lvla::Mat<float>::Zero(2, 6));
  };
  CHECK_THROWS_WITH(evaluate_episodes(short_chunks, task, seeds, eo, EvalOptions{}), Catch::Contains("7 entries"));
  const BatchChunkFn too_few = [](const std::vector<ChunkRequest>&) { return std::vector<lvla::Mat<float>>{}; };
  CHECK_THROWS_WITH(evaluate_episodes(too_few, task, seeds, eo, EvalOptions{}), Catch::Contains("0 chunks for 5 requests"));
}
