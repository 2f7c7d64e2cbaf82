// The Python extension `lvla`: the module, lvla.Error, lvla.Rng, the thread count, and the
// submodules lvla.sim (the xArm7 environment in Gymnasium's shape, tasks, the scripted expert,
// LIBERO-layout demonstrations) and lvla.lora (adapter files and an adapted linear layer on NumPy
// arrays). lvla.Policy and lvla.lifelong are in learning.cpp. docs/python.md describes the API.
#include "bindings.hpp"

#include <chrono>
#include <cmath>
#include <limits>

#include "lvla/core/threads.hpp"
#include "lvla/io/adapter_io.hpp"
#include "lvla/lora/lora.hpp"
#include "lvla/nn/linear.hpp"
#include "lvla/sim/sim.hpp"

namespace lvla_python {

using namespace lvla;

namespace {

// ---- lvla.sim ---------------------------------------------------------------------------------

/// A Gymnasium-style Box: shape, bounds and dtype, and a membership test; no gymnasium needed.
struct Box {
  py::array low, high;
  std::vector<py::ssize_t> shape;
  py::dtype dtype;
};

Box make_box(const std::vector<py::ssize_t>& shape, double lo, double hi, const py::dtype& dtype) {
  py::module_ np = py::module_::import("numpy");
  Box b;
  b.shape = shape;
  b.dtype = dtype;
  py::tuple sh(shape.size());
  for (std::size_t i = 0; i < shape.size(); ++i) sh[i] = shape[i];
  b.low = np.attr("full")(sh, lo, dtype);
  b.high = np.attr("full")(sh, hi, dtype);
  return b;
}

Box make_box(py::array low, py::array high, const py::dtype& dtype) {
  Box b;
  b.low = low.attr("astype")(dtype);
  b.high = high.attr("astype")(dtype);
  for (py::ssize_t i = 0; i < b.low.ndim(); ++i) b.shape.push_back(b.low.shape(i));
  b.dtype = dtype;
  return b;
}

bool box_contains(const Box& b, const py::handle& x) {
  if (!py::isinstance<py::array>(x)) return false;
  py::array a = py::reinterpret_borrow<py::array>(x);
  if (!a.dtype().is(b.dtype) || a.ndim() != static_cast<py::ssize_t>(b.shape.size())) return false;
  for (std::size_t i = 0; i < b.shape.size(); ++i)
    if (a.shape(static_cast<py::ssize_t>(i)) != b.shape[i]) return false;
  py::module_ np = py::module_::import("numpy");
  return np.attr("all")(np.attr("greater_equal")(a, b.low)).cast<bool>() &&
         np.attr("all")(np.attr("less_equal")(a, b.high)).cast<bool>();
}

const char* suite_name(sim::TaskSuite s) { return s == sim::TaskSuite::Lifelong ? "lifelong" : "pretrain"; }

sim::TaskSuite suite_from_name(const std::string& s) {
  if (s == "lifelong") return sim::TaskSuite::Lifelong;
  if (s == "pretrain") return sim::TaskSuite::Pretrain;
  throw Error("unknown task suite '" + s + "' (lifelong, pretrain)");
}

int task_id(const std::string& name) {
  const sim::Task& t = sim::find_task(name);  // throws listing the valid names
  return static_cast<int>(&t - &sim::all_tasks()[0]);
}

/// A task of the registry, by id (its properties read the registry).
struct TaskRef {
  int id = 0;
  const sim::Task& task() const { return sim::find_task(id); }
};

TaskRef task_argument(const py::handle& h) {
  if (py::isinstance<TaskRef>(h)) return h.cast<TaskRef>();
  if (py::isinstance<py::str>(h)) return TaskRef{task_id(h.cast<std::string>())};
  if (py::isinstance<py::int_>(h) && !py::isinstance<py::bool_>(h)) {
    const long long id = h.cast<long long>();
    const long long n = static_cast<long long>(sim::all_tasks().size());
    LVLA_CHECK(id >= 0 && id < n, "sim task id must be in [0, ", n, "), got ", id);
    return TaskRef{static_cast<int>(id)};
  }
  throw Error(detail::cat("a task is a name (str), a registry id (int) or an lvla.sim.Task, got ",
                          py::str(h.get_type()).cast<std::string>()));
}

/// An observation as a dict of NumPy arrays; the camera buffers move into the arrays (no copy).
py::dict observation_dict(sim::Observation&& o) {
  py::dict d;
  const py::ssize_t h = o.image_height, w = o.image_width;
  if (!o.agentview_rgb.empty()) d["agentview_rgb"] = owned_array(std::move(o.agentview_rgb), {h, w, 3});
  if (!o.wrist_rgb.empty()) d["wrist_rgb"] = owned_array(std::move(o.wrist_rgb), {h, w, 3});
  if (!o.agentview_depth.empty()) d["agentview_depth"] = owned_array(std::move(o.agentview_depth), {h, w});
  d["joint_pos"] = copy_vector(o.joint_pos);
  d["gripper"] = copy_vector(o.gripper);
  d["ee_pos"] = copy_vector(o.ee_pos);
  d["ee_quat"] = copy_vector(o.ee_quat);
  d["state"] = copy_vector(o.state_vector());
  return d;
}

/// The 7 entries of an action: a float32 / float64 array of shape (7,), or a sequence of numbers.
Eigen::Matrix<double, 7, 1> read_action(const py::handle& obj, const char* what) {
  Eigen::Matrix<double, 7, 1> a;
  if (py::isinstance<py::array>(obj) && py::reinterpret_borrow<py::array>(obj).dtype().is(py::dtype::of<float>())) {
    const auto arr = input_array<float>(obj, what, {7});
    for (int i = 0; i < 7; ++i) a[i] = static_cast<double>(arr.data()[i]);
    return a;
  }
  const auto arr = input_array<double>(obj, what, {7});
  for (int i = 0; i < 7; ++i) a[i] = arr.data()[i];
  return a;
}

/// lvla.sim.Env: one sim::Env behind the Gymnasium calls.
struct PyEnv {
  std::unique_ptr<sim::Env> env;
  sim::EnvOptions options;
  CallLock lock;
  bool started = false;  // reset() was called
  bool ended = false;    // the episode terminated or was truncated
  std::uint64_t seed = 0, next_seed = 0;

  sim::Env& get(const char* who) {
    LVLA_CHECK(env != nullptr, who, ": the environment is closed (make a new lvla.sim.Env)");
    return *env;
  }
};

py::dict env_info(const sim::Env& env, bool success, int step, std::uint64_t seed) {
  py::dict info;
  info["success"] = success;
  info["step"] = step;
  info["seed"] = seed;
  info["task"] = env.task().name;
  info["instruction"] = env.instruction();
  return info;
}

py::dict observation_space(const PyEnv& e) {
  const sim::EnvOptions& o = e.options;
  py::module_ np = py::module_::import("numpy");
  const py::dtype u8 = py::dtype::of<std::uint8_t>(), f32 = py::dtype::of<float>(), f64 = py::dtype::of<double>();
  const double inf = std::numeric_limits<double>::infinity();
  py::dict d;
  if (o.render) {
    d["agentview_rgb"] = make_box({o.image_height, o.image_width, 3}, 0, 255, u8);
    if (o.wrist_camera) d["wrist_rgb"] = make_box({o.image_height, o.image_width, 3}, 0, 255, u8);
    if (o.depth) d["agentview_depth"] = make_box({o.image_height, o.image_width}, 0, inf, f32);
  }
  // unbounded, as Gymnasium's MuJoCo environments leave theirs: MuJoCo's joint limits are soft
  // constraints, so a joint pushed against its limit reads slightly beyond the model's range, and
  // bounds at the range would make observation_space.contains() reject a real observation
  d["joint_pos"] = make_box({7}, -inf, inf, f64);
  d["gripper"] = make_box({2}, 0.0, sim::kFingerStroke, f64);
  d["ee_pos"] = make_box({3}, -inf, inf, f64);
  d["ee_quat"] = make_box({4}, -1.0, 1.0, f64);
  if (o.state_layout == sim::StateLayout::Gripper) {
    d["state"] = make_box({2}, 0.0, sim::kFingerStroke, f32);
  } else {
    std::vector<double> lo(16, -inf), hi(16, inf);
    for (int i = 7; i < 9; ++i) lo[static_cast<std::size_t>(i)] = 0.0, hi[static_cast<std::size_t>(i)] = sim::kFingerStroke;
    for (int i = 12; i < 16; ++i) lo[static_cast<std::size_t>(i)] = -1.0, hi[static_cast<std::size_t>(i)] = 1.0;
    d["state"] = make_box(py::array(py::cast(lo)), py::array(py::cast(hi)), f32);
  }
  return d;
}

py::dict demo_to_dict(sim::Demo&& demo) {
  py::dict d;
  const py::ssize_t n = demo.num_samples();
  d["actions"] = owned_array(std::move(demo.actions));
  py::dict obs;
  for (auto& kv : demo.images) {
    sim::ImageSequence& im = kv.second;
    obs[py::str(kv.first)] = owned_array(std::move(im.data), {im.n, im.height, im.width, im.channels});
  }
  for (auto& kv : demo.lowdim) obs[py::str(kv.first)] = owned_array(std::move(kv.second));
  d["obs"] = obs;
  d["rewards"] = owned_array(std::move(demo.rewards), {static_cast<py::ssize_t>(demo.rewards.size())});
  d["dones"] = owned_array(std::move(demo.dones), {static_cast<py::ssize_t>(demo.dones.size())});
  if (demo.states.size() > 0) d["states"] = owned_array(std::move(demo.states));
  else d["states"] = py::array_t<double>(std::vector<py::ssize_t>{n, 0});
  return d;
}

template <class T>
Mat<T> matrix_from(const py::handle& obj, const std::string& what, py::ssize_t cols) {
  const auto a = input_array<T>(obj, what, {-1, cols}, false);
  Mat<T> m(a.shape(0), a.shape(1));
  std::copy(a.data(), a.data() + a.size(), m.data());
  return m;
}

py::object dict_item(const py::dict& d, const char* key, const std::string& where, bool required) {
  if (d.contains(key)) return d[key];
  LVLA_CHECK(!required, where, ": missing key '", key, "'");
  return py::none();
}

sim::Demo demo_from_dict(const py::handle& h, const std::string& where) {
  LVLA_CHECK(py::isinstance<py::dict>(h), where, ": a demonstration is a dict (actions, obs, rewards, dones, states), got ",
             py::str(h.get_type()).cast<std::string>());
  const py::dict d = py::reinterpret_borrow<py::dict>(h);
  sim::Demo demo;
  demo.actions = matrix_from<double>(dict_item(d, "actions", where, true), where + "['actions']", 7);
  const py::ssize_t n = demo.actions.rows();
  const py::object obs = dict_item(d, "obs", where, false);
  if (!obs.is_none()) {
    LVLA_CHECK(py::isinstance<py::dict>(obs), where, "['obs'] must be a dict of arrays");
    for (auto kv : py::reinterpret_borrow<py::dict>(obs)) {
      const std::string key = py::str(kv.first).cast<std::string>();
      const std::string w = where + "['obs']['" + key + "']";
      LVLA_CHECK(py::isinstance<py::array>(kv.second), w, ": expected a NumPy array");
      const py::array a = py::reinterpret_borrow<py::array>(kv.second);
      if (a.ndim() == 4) {
        const auto img = input_array<std::uint8_t>(a, w + " (images are (N, H, W, C) uint8)", {n, -1, -1, -1});
        sim::ImageSequence im;
        im.n = static_cast<int>(img.shape(0));
        im.height = static_cast<int>(img.shape(1));
        im.width = static_cast<int>(img.shape(2));
        im.channels = static_cast<int>(img.shape(3));
        im.data.assign(img.data(), img.data() + img.size());
        demo.images[key] = std::move(im);
      } else {
        const auto low = input_array<double>(a, w + " (low-dimensional obs are (N, D) float64)", {n, -1});
        Mat<double> m(low.shape(0), low.shape(1));
        std::copy(low.data(), low.data() + low.size(), m.data());
        demo.lowdim[key] = std::move(m);
      }
    }
  }
  for (const char* key : {"rewards", "dones"}) {
    const py::object v = dict_item(d, key, where, false);
    if (v.is_none()) continue;
    const auto a = input_array<double>(v, where + "['" + key + "']", {n}, false);
    std::vector<double>& dst = std::string(key) == "rewards" ? demo.rewards : demo.dones;
    dst.assign(a.data(), a.data() + a.size());
  }
  const py::object st = dict_item(d, "states", where, false);
  if (!st.is_none()) {
    const auto a = input_array<double>(st, where + "['states']", {-1, -1}, false);
    if (a.shape(1) > 0) {
      LVLA_CHECK(a.shape(0) == n, where, "['states'] has ", a.shape(0), " rows for ", n, " actions");
      demo.states = Mat<double>(a.shape(0), a.shape(1));
      std::copy(a.data(), a.data() + a.size(), demo.states.data());
    }
  }
  return demo;
}

void bind_sim_module(py::module_& m) {
  m.doc() = "The bundled MuJoCo xArm7 tabletop: tasks, a Gymnasium-style environment, the scripted expert and "
            "LIBERO-layout demonstration files (docs/sim.md, docs/python.md).";

  m.def("suites", [] { return std::vector<std::string>{"lifelong", "pretrain"}; },
        "The task suites: 'lifelong' (the 10 tasks of the continual stream) and 'pretrain' (the 10 backbone tasks).");
  m.def("task_names", [](const std::string& suite) { return sim::task_names(suite_from_name(suite)); },
        py::arg("suite") = "lifelong", "Names of the tasks of one suite ('lifelong' or 'pretrain'), in registry order.");

  py::class_<TaskRef>(m, "Task", "One language-conditioned task of the registry (read-only).")
      .def(py::init([](const py::object& name_or_id) { return task_argument(name_or_id); }), py::arg("name_or_id"),
           "The task called `name_or_id` (str) or with that registry id (int); lvla.Error lists the valid names.")
      .def_property_readonly("id", [](const TaskRef& t) { return t.id; }, "Registry index (lifelong tasks first).")
      .def_property_readonly("name", [](const TaskRef& t) { return t.task().name; }, "Unique snake_case name.")
      .def_property_readonly("suite", [](const TaskRef& t) { return std::string(suite_name(t.task().suite)); },
                             "'lifelong' or 'pretrain'.")
      .def_property_readonly("instruction", [](const TaskRef& t) { return t.task().instruction; },
                             "The canonical instruction.")
      .def_property_readonly("paraphrases", [](const TaskRef& t) { return t.task().paraphrases; },
                             "Rewordings of the instruction (instruction variants 1..n).")
      .def_property_readonly("max_steps", [](const TaskRef& t) { return t.task().max_steps; },
                             "Episode step limit (1.5x the longest expert episode, docs/sim.md).")
      .def("instruction_variant", [](const TaskRef& t, int v) { return t.task().instruction_variant(v); },
           py::arg("variant"), "Variant 0 is the canonical instruction, 1..n the paraphrases.")
      .def("__repr__", [](const TaskRef& t) { return "lvla.sim.Task('" + t.task().name + "')"; })
      .def("__eq__", [](const TaskRef& a, const TaskRef& b) { return a.id == b.id; }, py::is_operator());  // another type: False

  m.def(
      "tasks",
      [](const py::object& suite) {
        std::vector<TaskRef> v;
        for (std::size_t i = 0; i < sim::all_tasks().size(); ++i) {
          const sim::Task& t = sim::all_tasks()[i];
          if (suite.is_none() || t.suite == suite_from_name(suite.cast<std::string>())) v.push_back({static_cast<int>(i)});
        }
        return v;
      },
      py::arg("suite") = py::none(), "Every task (or one suite's) as lvla.sim.Task objects, in registry order.");

  py::class_<Box>(m, "Box",
                  "A box in R^n as Gymnasium describes spaces: `shape`, `low`, `high` (arrays of `shape`) and `dtype`. "
                  "No gymnasium install is needed; `gymnasium.spaces.Box(b.low, b.high, b.shape, b.dtype)` converts it.")
      .def_readonly("shape", &Box::shape, "The shape of a member.")
      .def_readonly("low", &Box::low, "Lower bounds (an array of `shape`; -inf where unbounded).")
      .def_readonly("high", &Box::high, "Upper bounds (an array of `shape`; inf where unbounded).")
      .def_readonly("dtype", &Box::dtype, "The element type of a member.")
      .def("contains", &box_contains, py::arg("x"),
           "True when `x` is an array of this shape and dtype within the bounds.")
      .def(
          "sample",
          [](const Box& b, const py::object& rng) {
            Rng local;
            Rng* r = rng_argument(rng, local, "Box.sample");
            py::module_ np = py::module_::import("numpy");
            const py::array lo = b.low.attr("astype")("float64"), hi = b.high.attr("astype")("float64");
            py::array_t<double> out(b.shape);
            const auto l = py::array_t<double>(lo), h = py::array_t<double>(hi);
            for (py::ssize_t i = 0; i < out.size(); ++i) {
              const double a = l.data()[i], c = h.data()[i];
              LVLA_CHECK(std::isfinite(a) && std::isfinite(c), "Box.sample: the box is unbounded; only bounded boxes "
                         "(e.g. action_space) can be sampled");
              out.mutable_data()[i] = r->uniform(a, c);
            }
            return py::array(out.attr("astype")(b.dtype));
          },
          py::arg("rng") = 0, "A uniform member, drawn from an lvla.Rng or an int seed.")
      .def("__repr__", [](const Box& b) {
        return "Box(shape=" + shape_text(b.shape) + ", dtype=" + py::str(py::object(b.dtype)).cast<std::string>() + ")";
      });

  py::class_<PyEnv>(m, "Env", R"doc(
The xArm7 environment of one task, with Gymnasium's calls (no gymnasium import needed).

    env = lvla.sim.Env("open_drawer", image_size=64)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(action)   # action (7,) in [-1, 1]

`obs` is a dict of NumPy arrays: `agentview_rgb` (H, W, 3) uint8 (also `wrist_rgb`, `agentview_depth`
when enabled), `joint_pos` (7,), `gripper` (2,), `ee_pos` (3,), `ee_quat` (4,, w x y z) float64 and
`state` float32, the policy's robot state (16 for state_layout 'pose', 2 for 'gripper').
The camera images are the environment's own buffers handed over without a copy; the small state
arrays are copies. reward is 1.0 when the task's goal holds (LIBERO's sparse reward);
terminated = success, truncated = the step limit was reached without it; info['success'].
The GIL is released while the simulator steps; one call at a time per Env.
)doc")
      .def(py::init([](const py::object& task, int image_size, int image_height, int image_width, bool render,
                       bool wrist_camera, bool depth, int instruction_variant, int max_steps, const std::string& layout,
                       double layout_jitter, const std::string& drawer_approach, const std::string& state_layout,
                       const std::string& scenes, int render_threads) {
             const TaskRef t = task_argument(task);
             auto e = std::make_unique<PyEnv>();
             sim::EnvOptions& o = e->options;
             LVLA_CHECK(image_size >= 1, "Env: image_size must be >= 1, got ", image_size);
             o.image_height = image_height > 0 ? image_height : image_size;
             o.image_width = image_width > 0 ? image_width : image_size;
             o.render = render;
             o.wrist_camera = wrist_camera;
             o.depth = depth;
             o.instruction_variant = instruction_variant;
             o.max_steps = max_steps;
             o.layout = sim::layout_spread_from_name(layout);
             o.layout_jitter = layout_jitter;
             o.drawer_approach = sim::drawer_approach_from_name(drawer_approach);
             o.state_layout = sim::state_layout_from_name(state_layout);
             o.scenes = sim::scene_set_from_name(scenes);
             o.render_threads = render_threads;
             {
               py::gil_scoped_release nogil;
               e->env = std::make_unique<sim::Env>(t.id, o);  // validates the options
             }
             return e;
           }),
           py::arg("task"), py::kw_only(), py::arg("image_size") = 64, py::arg("image_height") = 0,
           py::arg("image_width") = 0, py::arg("render") = true, py::arg("wrist_camera") = false,
           py::arg("depth") = false, py::arg("instruction_variant") = 0, py::arg("max_steps") = 0,
           py::arg("layout") = "narrow", py::arg("layout_jitter") = 0.025, py::arg("drawer_approach") = "gap",
           py::arg("state_layout") = "pose", py::arg("scenes") = "single", py::arg("render_threads") = 1,
           R"doc(The environment of `task` (a name, a registry id or an lvla.sim.Task).

image_size sets square camera images (image_height / image_width override one side); render False
gives state-only observations; instruction_variant 0 is the canonical instruction, 1..3 paraphrases;
max_steps 0 keeps the task's limit; layout 'narrow' or 'wide'; drawer_approach 'gap' or 'contact';
state_layout 'pose' (16) or 'gripper' (2); scenes 'single' or 'multi'. Bad values raise lvla.Error.)doc")
      .def(
          "reset",
          [](PyEnv& e, const py::object& seed, const py::object& options) {
            LVLA_CHECK(options.is_none() || (py::isinstance<py::dict>(options) && py::len(options) == 0),
                       "Env.reset: no reset options are supported (pass seed=...; instruction variants, layouts and "
                       "sizes are Env(...) arguments)");
            std::uint64_t s = e.next_seed;
            if (!seed.is_none()) {
              LVLA_CHECK(py::isinstance<py::int_>(seed) && !py::isinstance<py::bool_>(seed),
                         "Env.reset: seed must be an int >= 0 or None, got ", py::str(seed.get_type()).cast<std::string>());
              LVLA_CHECK(seed.cast<py::int_>().attr("__ge__")(0).cast<bool>() &&
                             seed.cast<py::int_>().attr("__lt__")(py::int_(1).attr("__lshift__")(64)).cast<bool>(),
                         "Env.reset: seed must be in [0, 2**64), got ", py::str(seed).cast<std::string>());
              s = seed.cast<std::uint64_t>();
            }
            sim::Observation obs;
            bool success = false;
            {
              py::gil_scoped_release nogil;
              std::lock_guard<std::mutex> g(e.lock.mutex);
              sim::Env& env = e.get("Env.reset");
              obs = env.reset(s);
              success = env.success();
            }
            e.started = true;
            e.ended = false;
            e.seed = s;
            e.next_seed = s + 1;
            return py::make_tuple(observation_dict(std::move(obs)), env_info(*e.env, success, 0, s));
          },
          py::kw_only(), py::arg("seed") = py::none(), py::arg("options") = py::none(),
          R"doc(Starts the episode named by `seed` and returns (obs, info).

The same seed gives the same episode. seed None takes the previous reset's seed + 1 (0 at first),
so a sequence of reset() calls is reproducible too.)doc")
      .def(
          "step",
          [](PyEnv& e, const py::handle& action) {
            const Eigen::Matrix<double, 7, 1> a = read_action(action, "Env.step: action");
            sim::StepResult r;
            {
              py::gil_scoped_release nogil;
              std::lock_guard<std::mutex> g(e.lock.mutex);
              sim::Env& env = e.get("Env.step");
              LVLA_CHECK(e.started, "Env.step: call reset(seed=...) before step()");
              LVLA_CHECK(!e.ended, "Env.step: the episode has ended (terminated or truncated); call reset()");
              r = env.step(a);
            }
            e.ended = r.done;
            const bool truncated = r.done && !r.success;
            return py::make_tuple(observation_dict(std::move(r.obs)), r.success ? 1.0 : 0.0, r.success, truncated,
                                  env_info(*e.env, r.success, r.step, e.seed));
          },
          py::arg("action"),
          R"doc(Applies one 7-D action for one 50 ms control period: (dx, dy, dz, rx, ry, rz, grip) in [-1, 1]
(clipped), a float32 / float64 array of shape (7,) or a sequence of 7 numbers.

Returns (obs, reward, terminated, truncated, info). Other dtypes, shapes, NaN or Inf raise lvla.Error,
as does a step after the episode ended (call reset()).)doc")
      .def(
          "render",
          [](PyEnv& e, int height, int width) {
            sim::CameraFrame f;
            {
              py::gil_scoped_release nogil;
              std::lock_guard<std::mutex> g(e.lock.mutex);
              sim::Env& env = e.get("Env.render");
              LVLA_CHECK(e.started, "Env.render: call reset(seed=...) first");
              const int h = height > 0 ? height : e.options.image_height;
              const int w = width > 0 ? width : e.options.image_width;
              LVLA_CHECK(h <= 4096 && w <= 4096, "Env.render: the image size must be at most 4096, got ", h, " x ", w);
              f = env.render_agentview(h, w);
            }
            return owned_array(std::move(f.rgb), {f.height, f.width, 3});
          },
          py::arg("height") = 0, py::arg("width") = 0,
          "The agentview camera's RGB image (H, W, 3) uint8 of the current state (render_mode 'rgb_array'), at the "
          "env's image size or at height x width (e.g. 256 x 256 for videos).")
      .def(
          "close",
          [](PyEnv& e) {
            py::gil_scoped_release nogil;
            std::lock_guard<std::mutex> g(e.lock.mutex);
            e.env.reset();
          },
          "Frees the simulator; any later call but close() raises lvla.Error.")
      .def("__enter__", [](py::object self) { return self; })
      .def("__exit__", [](PyEnv& e, py::args) {
        py::gil_scoped_release nogil;
        std::lock_guard<std::mutex> g(e.lock.mutex);
        e.env.reset();
      })
      .def_property_readonly("closed", [](const PyEnv& e) { return e.env == nullptr; }, "Whether close() was called.")
      .def(
          "success",
          [](PyEnv& e) {
            std::lock_guard<std::mutex> g(e.lock.mutex);
            LVLA_CHECK(e.started, "Env.success: call reset(seed=...) first");
            return e.get("Env.success").success();
          },
          "Whether the task's goal holds in the current state.")
      .def(
          "get_state",
          [](PyEnv& e) {
            std::lock_guard<std::mutex> g(e.lock.mutex);
            std::vector<double> s = e.get("Env.get_state").get_state();
            const py::ssize_t n = static_cast<py::ssize_t>(s.size());
            return owned_array(std::move(s), {n});
          },
          "The flat simulator state (time, qpos, qvel, act, lamp latch) as float64, for set_state().")
      .def(
          "set_state",
          [](PyEnv& e, const py::handle& state) {
            std::lock_guard<std::mutex> g(e.lock.mutex);
            sim::Env& env = e.get("Env.set_state");
            const auto a = input_array<double>(state, "Env.set_state: state", {env.state_size()}, false);
            env.set_state(std::vector<double>(a.data(), a.data() + a.size()));
            e.started = true;
            e.ended = false;
            return observation_dict(env.observe());
          },
          py::arg("state"),
          "Restores a get_state() array (float64, (state_size,)) and returns the observation there; the episode's "
          "step count restarts at 0 (LIBERO-style stored initial states).")
      .def_property_readonly("task", [](PyEnv& e) { return TaskRef{task_id(e.get("Env.task").task().name)}; },
                             "The lvla.sim.Task.")
      .def_property_readonly("instruction", [](PyEnv& e) { return e.get("Env.instruction").instruction(); },
                             "The instruction of the chosen instruction_variant.")
      .def_property_readonly("max_steps", [](PyEnv& e) { return e.get("Env.max_steps").max_steps(); },
                             "The episode's step limit.")
      .def_property_readonly("steps", [](PyEnv& e) { return e.get("Env.steps").steps(); },
                             "Control steps taken in this episode.")
      .def_property_readonly("state_size", [](PyEnv& e) { return e.get("Env.state_size").state_size(); },
                             "Length of get_state().")
      .def_property_readonly("observation_space", &observation_space,
                             "A dict of lvla.sim.Box, one per observation key (shapes, bounds, dtypes).")
      .def_property_readonly(
          "action_space", [](const PyEnv&) { return make_box({7}, -1.0, 1.0, py::dtype::of<double>()); },
          "lvla.sim.Box((7,), -1, 1, float64): delta position, delta rotation (axis-angle), gripper.")
      .def_property_readonly("render_mode", [](const PyEnv&) { return std::string("rgb_array"); },
                             "Always 'rgb_array': render() returns an image.")
      .def_property_readonly(
          "metadata",
          [](const PyEnv&) {
            py::dict d;
            d["render_modes"] = std::vector<std::string>{"rgb_array"};
            d["render_fps"] = sim::kControlHz;
            return d;
          },
          "Gymnasium's metadata: render modes and the control rate (20 Hz).")
      .def("__repr__", [](PyEnv& e) {
        return e.env ? "lvla.sim.Env('" + e.env->task().name + "')" : std::string("lvla.sim.Env(<closed>)");
      });

  struct PyExpert {
    sim::ScriptedExpert expert;
  };
  py::class_<PyExpert>(m, "Expert", R"doc(
The scripted expert of an environment's task, as a callable policy: `action = expert(env)` gives
the next action (7,) float64 for the env's current state. It restarts its plan whenever the env
starts a new episode and is deterministic: the same episode gives the same actions.
)doc")
      .def(py::init<>(), "A new expert; it follows whichever env it is called with, from that env's episode start.")
      .def(
          "__call__",
          [](PyExpert& x, PyEnv& e) {
            Eigen::Matrix<double, 7, 1> a;
            {
              py::gil_scoped_release nogil;
              std::lock_guard<std::mutex> g(e.lock.mutex);
              sim::Env& env = e.get("Expert");
              LVLA_CHECK(e.started, "Expert: the env has not been reset (call env.reset(seed=...))");
              a = x.expert.act(env);
            }
            return copy_vector(a);
          },
          py::arg("env"), "The next action (7,) float64 for `env`'s current state.")
      .def_property_readonly("phase", [](const PyExpert& x) { return x.expert.phase_name(); },
                             "Name of the running phase of the plan.")
      .def_property_readonly("finished", [](const PyExpert& x) { return x.expert.finished(); },
                             "True once the plan has run through.")
      .def_property_readonly("waypoint", [](const PyExpert& x) { return copy_vector(x.expert.waypoint()); },
                             "World TCP position (3,) the last call steered toward.");

  m.def(
      "read_demos",
      [](const std::string& path) {
        sim::DemoDataset ds;
        {
          py::gil_scoped_release nogil;
          ds = sim::read_demo_dataset(path);
        }
        py::dict out;
        out["instruction"] = ds.instruction;
        out["problem_info"] = ds.problem_info;
        out["env_args"] = ds.env_args;
        py::list demos;
        for (sim::Demo& d : ds.demos) demos.append(demo_to_dict(std::move(d)));
        out["demos"] = demos;
        return out;
      },
      py::arg("path"), R"doc(Reads a demonstration file in the LIBERO / robomimic HDF5 layout (ours or LIBERO's).

Returns {'instruction', 'problem_info' (JSON text), 'env_args' (JSON text), 'demos': [demo, ...]},
each demo {'actions' (N, 7) float64, 'obs': {key: (N, H, W, 3) uint8 or (N, D) float64},
'rewards' (N,), 'dones' (N,), 'states' (N, S) float64}; arrays are handed over without a copy.
A missing or malformed file raises lvla.Error naming the file and the key.)doc");

  m.def(
      "write_demos",
      [](const std::string& path, const py::dict& dataset) {
        sim::DemoDataset ds;
        const py::object instr = dict_item(dataset, "instruction", "write_demos", true);
        ds.instruction = instr.cast<std::string>();
        if (dataset.contains("problem_info")) ds.problem_info = dataset["problem_info"].cast<std::string>();
        else ds.problem_info = nlohmann::json{{"language_instruction", ds.instruction}}.dump();
        if (dataset.contains("env_args")) ds.env_args = dataset["env_args"].cast<std::string>();
        const py::object demos = dict_item(dataset, "demos", "write_demos", true);
        LVLA_CHECK(py::isinstance<py::list>(demos) || py::isinstance<py::tuple>(demos),
                   "write_demos: 'demos' must be a list of demo dicts");
        std::size_t i = 0;
        for (const py::handle& d : demos) ds.demos.push_back(demo_from_dict(d, "write_demos: demos[" + std::to_string(i++) + "]"));
        py::gil_scoped_release nogil;
        sim::write_demo_dataset(path, ds);
      },
      py::arg("path"), py::arg("dataset"),
      R"doc(Writes `dataset` (the dict read_demos returns) in the LIBERO layout, atomically.

actions (N, 7), low-dimensional obs (N, D), rewards, dones (N,) and states (N, S) must be float64,
images (N, H, W, C) uint8, all C-contiguous with N rows; anything else raises lvla.Error (no
conversion is made). The arrays are copied into the file's buffers.)doc");

  m.def(
      "collect_demo",
      [](PyEnv& e, std::uint64_t seed) {
        sim::Demo d;
        bool ok = false;
        {
          py::gil_scoped_release nogil;
          std::lock_guard<std::mutex> g(e.lock.mutex);
          d = sim::collect_expert_demo(e.get("collect_demo"), seed, &ok);
        }
        e.started = true;
        e.ended = true;
        e.seed = seed;
        e.next_seed = seed + 1;
        return py::make_tuple(demo_to_dict(std::move(d)), ok);
      },
      py::arg("env"), py::arg("seed"),
      "Runs the scripted expert for one episode of `env` from `seed` and records it: (demo dict as read_demos gives "
      "it, success). The env's episode has ended afterwards (call reset()).");
}

// ---- lvla.lora --------------------------------------------------------------------------------

/// lvla.lora.AdaptedLinear: a frozen linear layer y = x W^T + b with one adapter (a LoRA or the
/// dual-timescale LoRA and its gate), its parameters in a ParamStore as a model keeps them.
struct PyAdaptedLinear {
  ParamStore<float> store;
  Linear<float> base;
  std::unique_ptr<AdapterSet<float>> set;
  AdapterConfig cfg;
  Index in = 0, out = 0;
  std::string name;
  // the last forward, for backward
  Mat<float> x, context;
  std::vector<unsigned char> replay;
  bool has_replay = false, has_forward = false;
  Index tokens = 0;
  LinearCache<float> cache;
  AdapterSetCache<float> acache;
  GemmWorkspace<float> ws;
  CallLock lock;

  bool dual() const { return cfg.kind == AdapterKind::DualLora; }

  AdapterContext<float> adapter_context() {
    AdapterContext<float> ctx;
    if (dual()) {
      ctx.context = &context;
      ctx.tokens_per_sample = tokens;
      ctx.replay = has_replay ? &replay : nullptr;
    }
    return ctx;
  }
};

std::vector<std::string> adapter_tensor_names(const PyAdaptedLinear& l) {
  std::vector<std::string> names;
  for (const ParamTensorInfo& t : l.store.tensors()) names.push_back(t.name);
  return names;
}

py::array_t<float> tensor_view(PyAdaptedLinear& l, const std::string& name, bool grad, const py::handle& self) {
  const ParamTensorInfo* t = l.store.find(name);
  LVLA_CHECK(t != nullptr, "AdaptedLinear: no tensor '", name, "'; it has: ", [&] {
    std::string s;
    for (const std::string& n : adapter_tensor_names(l)) s += (s.empty() ? "" : ", ") + n;
    return s;
  }());
  MatMap<float> v = grad ? l.store.grad(name) : l.store.value(name);
  if (t->is_vector) return view_array<float>(v.data(), {static_cast<py::ssize_t>(t->size())}, self);
  return view_array<float>(v.data(), {static_cast<py::ssize_t>(t->rows), static_cast<py::ssize_t>(t->cols)}, self);
}

// {name: view} of every tensor of the layer `self` (an AdaptedLinear): the values, or the gradients.
py::dict tensor_views(const py::object& self, bool grad) {
  PyAdaptedLinear& l = self.cast<PyAdaptedLinear&>();
  py::dict d;
  for (const std::string& n : adapter_tensor_names(l)) d[py::str(n)] = tensor_view(l, n, grad, self);
  return d;
}

void bind_lora_module(py::module_& m) {
  m.doc() = "LoRA and dual-timescale LoRA on NumPy arrays, and adapter files in PEFT's names (docs/lora.md).";

  py::class_<PyAdaptedLinear>(m, "AdaptedLinear", R"doc(
A frozen linear layer y = x W^T + b with one adapter, float32, as lvla's models hold them:

- kind 'lora':       y += g (x A^T) B^T, g = alpha / r (PEFT's LoRA; rslora: alpha / sqrt(r));
- kind 'dual_lora':  y += g ((1 - a_b) (x A_sh^T) B_sh^T + a_b (x A_lg^T) B_lg^T), with the gate
  a_b = sigmoid(w . tanh(W_phi c_b + b_phi) + b) of sample b's context c_b (paper eqs. 2-6).

`params()` and `grads()` are writable NumPy views of the layer's tensors (no copies), under the
names its adapter files use: `<name>.lora_A.weight` (r, in), `<name>.lora_B.weight` (out, r), for the
dual kind `<name>.lora_{A,B}_{short,long}.weight` and `lora_gate.*`, and the frozen
`<name>.weight` (out, in) / `<name>.bias` (out,). x, dy and contexts must be C-contiguous float32
arrays (they are read in place); outputs are new arrays.
)doc")
      .def(py::init([](Index in_features, Index out_features, const std::string& kind, Index rank, double alpha,
                       bool rslora, bool bias, Index context_dim, Index gate_projection_dim, double initial_alpha,
                       std::uint64_t seed, const std::string& name) {
             auto l = std::make_unique<PyAdaptedLinear>();
             LVLA_CHECK(kind == "lora" || kind == "dual_lora", "AdaptedLinear: kind must be 'lora' or 'dual_lora', got '",
                        kind, "'");
             LVLA_CHECK(!name.empty(), "AdaptedLinear: name must not be empty");
             l->in = in_features;
             l->out = out_features;
             l->name = name;
             l->cfg.kind = adapter_kind_from_name(kind);
             l->cfg.lora.rank = rank;
             l->cfg.lora.alpha = alpha;
             l->cfg.lora.rslora = rslora;
             l->cfg.context_dim = l->cfg.kind == AdapterKind::DualLora ? context_dim : 0;
             l->cfg.gate_projection_dim = gate_projection_dim;
             l->cfg.initial_alpha = initial_alpha;
             LVLA_CHECK(l->cfg.kind != AdapterKind::DualLora || context_dim > 0,
                        "AdaptedLinear: kind 'dual_lora' needs context_dim > 0 (the gate's context width), got ", context_dim);
             l->store.add_group("backbone", {0.0, 0.0, true});
             linear_register(l->store, "backbone", name, in_features, out_features, bias, l->base);
             l->set = std::make_unique<AdapterSet<float>>(l->cfg);
             l->set->attach(l->base, name, in_features, out_features);
             l->set->register_params(l->store);
             l->store.finalize();
             Rng rng(seed);
             linear_init(l->base.w, rng);
             l->set->init(rng);
             return l;
           }),
           py::arg("in_features"), py::arg("out_features"), py::kw_only(), py::arg("kind") = "lora",
           py::arg("rank") = 8, py::arg("alpha") = 16.0, py::arg("rslora") = false, py::arg("bias") = true,
           py::arg("context_dim") = 0, py::arg("gate_projection_dim") = 32, py::arg("initial_alpha") = 0.5,
           py::arg("seed") = 0, py::arg("name") = "proj",
           R"doc(A layer of `in_features` inputs and `out_features` outputs. W0 and b are drawn from Rng(seed)
(U(-1/sqrt(in), 1/sqrt(in))), the adapter initialised as PEFT does (A random, B = 0: a no-op at
first); the dual kind's gate starts at alpha = initial_alpha for every context.)doc")
      .def_property_readonly("kind", [](const PyAdaptedLinear& l) { return std::string(adapter_kind_name(l.cfg.kind)); },
                             "'lora' or 'dual_lora'.")
      .def_property_readonly("in_features", [](const PyAdaptedLinear& l) { return l.in; }, "Inputs of the layer (columns of x).")
      .def_property_readonly("out_features", [](const PyAdaptedLinear& l) { return l.out; }, "Outputs of the layer (columns of y).")
      .def_property_readonly("rank", [](const PyAdaptedLinear& l) { return l.cfg.lora.rank; }, "r, the rank of each pathway.")
      .def_property_readonly("scale", [](const PyAdaptedLinear& l) { return l.cfg.lora.scale(); },
                             "g = alpha / r (alpha / sqrt(r) with rslora).")
      .def_property_readonly("context_dim", [](const PyAdaptedLinear& l) { return l.cfg.context_dim; }, "Width of the gate's context (0 for kind 'lora').")
      .def("tensor_names", &adapter_tensor_names, "Names of every tensor, frozen base first.")
      .def(
          "params", [](py::object self) { return tensor_views(self, false); },
          "Writable views {name: array} of every parameter (write into them to set values; no copies).")
      .def(
          "grads", [](py::object self) { return tensor_views(self, true); },
          "Views {name: array} of the gradients backward() accumulated (the frozen base's stay zero).")
      .def(
          "zero_grad",
          [](PyAdaptedLinear& l) {
            std::lock_guard<std::mutex> g(l.lock.mutex);
            l.store.zero_grad();
          },
          "Sets every gradient to zero (backward() adds into them).")
      .def(
          "forward",
          [](PyAdaptedLinear& l, const py::handle& x, const py::object& context, const py::object& replay) {
            // inputs are checked with the GIL held; the layer's state is touched only under its
            // lock with the GIL released (a thread waiting for the lock never holds the GIL)
            const auto xa = input_array<float>(x, "AdaptedLinear.forward: x", {-1, l.in}, false);
            py::array_t<float> ca;
            std::vector<unsigned char> mask;
            const bool dual = l.dual();
            if (dual) {
              LVLA_CHECK(!context.is_none(), "AdaptedLinear.forward: kind 'dual_lora' needs context (B, ",
                         l.cfg.context_dim, ") float32, one row per sample");
              ca = input_array<float>(context, "AdaptedLinear.forward: context", {-1, l.cfg.context_dim}, false);
              LVLA_CHECK(ca.shape(0) > 0 && xa.shape(0) % ca.shape(0) == 0, "AdaptedLinear.forward: x has ",
                         xa.shape(0), " rows, not a multiple of the ", ca.shape(0), " samples of context");
              if (!replay.is_none()) {
                py::module_ np = py::module_::import("numpy");
                const py::array r = np.attr("asarray")(replay);
                LVLA_CHECK(r.ndim() == 1 && r.shape(0) == ca.shape(0), "AdaptedLinear.forward: replay must have shape (",
                           ca.shape(0), ",), one 0 / 1 per sample, got ", shape_text(r));
                LVLA_CHECK(np.attr("all")(np.attr("logical_or")(np.attr("equal")(r, 0), np.attr("equal")(r, 1))).cast<bool>(),
                           "AdaptedLinear.forward: replay holds 0 (current) or 1 (replay) per sample");
                const auto ra = input_array<std::uint8_t>(r.attr("astype")("uint8"), "AdaptedLinear.forward: replay", {ca.shape(0)});
                mask.assign(ra.data(), ra.data() + ra.size());
              }
            } else {
              LVLA_CHECK(context.is_none() && replay.is_none(),
                         "AdaptedLinear.forward: context and replay are for kind 'dual_lora' only");
            }
            Mat<float> y;
            {
              py::gil_scoped_release nogil;
              std::lock_guard<std::mutex> g(l.lock.mutex);
              l.x = Eigen::Map<const Mat<float>>(xa.data(), xa.shape(0), xa.shape(1));
              l.has_replay = !mask.empty();
              l.replay = std::move(mask);
              if (dual) {
                l.context = Eigen::Map<const Mat<float>>(ca.data(), ca.shape(0), ca.shape(1));
                l.tokens = xa.shape(0) / ca.shape(0);
              }
              AdapterContext<float> ctx = l.adapter_context();
              l.acache.gate.out.pending = false;  // a forward without backward is allowed here
              l.set->forward_begin(ctx, l.acache);
              y.resize(l.x.rows(), l.out);
              linear_forward(l.base, l.x, y, l.cache, ctx, l.ws);
              l.has_forward = true;
            }
            return owned_array(std::move(y));
          },
          py::arg("x"), py::arg("context") = py::none(), py::arg("replay") = py::none(),
          R"doc(y (N, out) of x (N, in). The dual kind needs context (B, context_dim), one row per sample, with
N = B * T rows of x (T per sample, in order), and takes an optional replay mask (B,) of 0 / 1: the
short-term pathway learns only from current samples (0), the long-term one only from replay
samples (1), the gate and dL/dx from all (eq. 4); without a mask both learn from every row.)doc")
      .def(
          "backward",
          [](PyAdaptedLinear& l, const py::handle& dy) {
            const auto da = input_array<float>(dy, "AdaptedLinear.backward: dy", {-1, l.out}, false);
            Mat<float> dx;
            {
              py::gil_scoped_release nogil;
              std::lock_guard<std::mutex> g(l.lock.mutex);
              LVLA_CHECK(l.has_forward, "AdaptedLinear.backward: call forward() first (backward reads its inputs)");
              check_shape("AdaptedLinear.backward: dy", da.shape(0), da.shape(1), l.x.rows(), l.out);
              dx = Mat<float>::Zero(l.x.rows(), l.in);
              const Mat<float> dym = Eigen::Map<const Mat<float>>(da.data(), da.shape(0), da.shape(1));
              AdapterContext<float> ctx = l.adapter_context();
              ctx.batch = l.dual() ? &l.acache.gate.out : nullptr;
              linear_backward(l.base, l.x, dym, &dx, l.cache, ctx, l.ws);
              l.set->backward_end(l.acache);
              l.has_forward = false;
            }
            return owned_array(std::move(dx));
          },
          py::arg("dy"),
          "Backpropagates dL/dy (N, out) of the last forward: returns dL/dx (N, in) and adds the adapter's (and the "
          "gate's) parameter gradients into grads(). One backward per forward.")
      .def(
          "alpha",
          [](PyAdaptedLinear& l, const py::handle& context) {
            LVLA_CHECK(l.dual(), "AdaptedLinear.alpha: only kind 'dual_lora' has a gate");
            const auto ca = input_array<float>(context, "AdaptedLinear.alpha: context", {-1, l.cfg.context_dim}, false);
            std::lock_guard<std::mutex> g(l.lock.mutex);
            const Mat<float> c = Eigen::Map<const Mat<float>>(ca.data(), ca.shape(0), ca.shape(1));
            Mat<float> a = l.set->gate()->alpha(c);
            return owned_array(std::move(a));
          },
          py::arg("context"), "The gate's alpha (B, 1) for contexts (B, context_dim): 0 the short-term pathway, 1 the long-term.")
      .def(
          "save",
          [](PyAdaptedLinear& l, const std::string& path) {
            py::gil_scoped_release nogil;
            std::lock_guard<std::mutex> g(l.lock.mutex);
            save_adapters(path, *l.set, l.store);
          },
          py::arg("path"),
          "Writes the adapter tensors (not W0) to a safetensors file, atomically: a 'lora' file holds exactly PEFT's "
          "`<name>.lora_A.weight` / `<name>.lora_B.weight` with metadata format=pt, so "
          "safetensors.torch.load_file reads it as a PEFT state dict.")
      .def(
          "load",
          [](PyAdaptedLinear& l, const std::string& path) {
            py::gil_scoped_release nogil;
            std::lock_guard<std::mutex> g(l.lock.mutex);
            load_adapters(path, *l.set, l.store);
          },
          py::arg("path"),
          "Reads an adapter file (ours, or PEFT's for a 'lora' layer) into this layer. A file for another shape, "
          "rank, scale, module name or kind raises lvla.Error and leaves the layer unchanged.")
      .def("__repr__", [](const PyAdaptedLinear& l) {
        return detail::cat("lvla.lora.AdaptedLinear(", l.in, ", ", l.out, ", kind='", adapter_kind_name(l.cfg.kind),
                           "', rank=", l.cfg.lora.rank, ")");
      });

  m.def(
      "read_adapter_file",
      [](const std::string& path) {
        SafetensorsContents f;
        {
          py::gil_scoped_release nogil;
          f = safetensors_load(path);
        }
        py::dict tensors;
        for (const NamedTensor& t : f.tensors) {
          std::vector<py::ssize_t> shape(t.shape.begin(), t.shape.end());
          tensors[py::str(t.name)] = owned_array(tensor_values<float>(t), shape);
        }
        py::dict meta;
        for (const auto& kv : f.metadata) meta[py::str(kv.first)] = kv.second;
        return py::make_tuple(tensors, meta);
      },
      py::arg("path"),
      "(tensors, metadata) of a safetensors adapter file: {name: float32 array in the file's shape} and its "
      "metadata strings (format, lvla.adapter_kind, lvla.rank, lvla.lora_alpha, ...). Missing or corrupt files "
      "raise lvla.Error.");
}

void bind_sim_timing(py::module_& m) {
  m.def(
      "step_loop",
      [](PyEnv& e, const py::handle& action, int n) {
        const Eigen::Matrix<double, 7, 1> a = read_action(action, "step_loop: action");
        std::vector<double> secs;
        py::gil_scoped_release nogil;
        std::lock_guard<std::mutex> g(e.lock.mutex);
        sim::Env& env = e.get("step_loop");
        std::uint64_t seed = e.next_seed;
        env.reset(seed++);
        for (int i = 0; i < n; ++i) {
          const auto t0 = std::chrono::steady_clock::now();
          const sim::StepResult r = env.step(a);
          secs.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
          if (r.done) env.reset(seed++);
        }
        e.started = true;
        e.ended = true;  // the Python episode state is gone: reset() before stepping again
        return secs;
      },
      py::arg("env"), py::arg("action"), py::arg("n"),
      "Seconds of each of n sim::Env::step calls made from C++ with one action (untimed resets between episodes).");
}

}  // namespace

void bind_sim(py::module_& m) { bind_sim_module(m); }
void bind_sim_timing_into(py::module_& m) { bind_sim_timing(m); }
void bind_lora(py::module_& m) { bind_lora_module(m); }

}  // namespace lvla_python

PYBIND11_MODULE(lvla, m) {
  namespace py = pybind11;
  using namespace lvla_python;
  m.doc() = R"doc(lvla: lifelong vision-language-action learning (the LifelongVLA paper in miniature).

Submodules: lvla.sim (the xArm7 tasks and a Gymnasium-style environment), lvla.lora (LoRA and
dual-timescale LoRA layers, PEFT adapter files), lvla.lifelong (methods, streams and metrics);
lvla.Policy loads a checkpoint and samples action chunks. Every library error is an lvla.Error.
See docs/python.md.)doc";
  m.attr("__version__") = "0.1.0";

  static py::exception<lvla::Error> error(m, "Error", PyExc_RuntimeError);
  error.doc() = "Raised for every lvla::Error of the C++ library; its message says what was wrong and what to do.";
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const lvla::Error& e) {
      error(e.what());
    }
  });

  py::class_<lvla::Rng>(m, "Rng", R"doc(
The library's seeded generator (xoshiro256**): every random draw of lvla goes through one, so a
seed names a result. Pass one to Policy.act to continue a sampler across calls.)doc")
      .def(py::init<std::uint64_t>(), py::arg("seed") = 0, "A generator seeded with `seed` (any 64-bit value).")
      .def("next_u64", &lvla::Rng::next_u64, "Next 64 random bits.")
      .def("uniform", [](lvla::Rng& r, double lo, double hi) { return r.uniform(lo, hi); }, py::arg("lo") = 0.0,
           py::arg("hi") = 1.0, "A uniform draw in [lo, hi).")
      .def("normal", [](lvla::Rng& r) { return r.normal(); }, "A standard normal draw.")
      .def("fork", &lvla::Rng::fork, py::arg("stream"),
           "An independent generator for `stream`, derived from this one's state without advancing it.")
      .def("__repr__", [](const lvla::Rng&) { return std::string("lvla.Rng(...)"); });

  m.def("set_num_threads", &lvla::set_num_threads, py::arg("n"),
        "Threads each lvla kernel may use (1 to 256; results do not depend on the count).");
  m.def("num_threads", &lvla::num_threads, "The threads each lvla kernel may use.");

  py::module_ sim = m.def_submodule("sim");
  bind_sim(sim);
  py::module_ lora = m.def_submodule("lora");
  bind_lora(lora);
  bind_policy(m);
  py::module_ timing = m.attr("_timing");
  bind_sim_timing_into(timing);
  py::module_ lifelong = m.def_submodule("lifelong");
  bind_lifelong(lifelong);
}
