// Closed-loop rollouts of a saved policy (a run's final_policy.safetensors, or a backbone) with
// chosen execution settings, and a trace of how each episode ended: which cubes were grasped and
// lifted, where the fingers first closed against the nearest cube, where every object came to
// rest, the drawer, the lamp and the door. What a success rate alone does not say: whether a
// failed pick-and-place missed the grasp (sideways, or closing too high), dropped the cube, or
// stalled before the last step.
//
// The episodes are the lifelong stream's own by default (task i of the canonical order: seeds
// 500000 + 1000 i + e), so with the same settings the success rates are those of a stream's final
// evaluation in distribution (not sample by sample: this program's sampler has its own seed).
// Writes a JSON report atomically.
#include <CLI/CLI.hpp>

#include <iostream>
#include <sstream>

#include "pipeline.hpp"

using namespace lvla;
using namespace lvla_pipeline;

namespace {

constexpr int kCubes = 3;  // red, green, blue: Object 0..2

// What one episode did, from the simulator state after every control step.
struct Trace {
  std::uint64_t seed = 0;
  bool success = false;
  int steps = 0;
  double max_z[kCubes] = {0, 0, 0};      // highest centre of each cube (m)
  int grasp_steps[kCubes] = {0, 0, 0};   // steps with the cube between the fingers
  int first_grasp[kCubes] = {-1, -1, -1};
  double drawer_max = 0;                  // widest drawer opening (m)
  int lamp_step = -1;                     // step at which the lamp came on (-1: never)
  // the first time the fingers close in (opening below kClosing): where the TCP was against the
  // nearest cube, to tell a grasp that missed sideways from one closed too high or too early
  int close_step = -1;
  Eigen::Vector3d close_tcp = Eigen::Vector3d::Zero(), close_offset = Eigen::Vector3d::Zero();
  int close_cube = -1;
  // the state after the last step
  Eigen::Vector3d end_pos[sim::kNumObjects], end_tcp = Eigen::Vector3d::Zero();
  double end_drawer = 0, end_door = 0;
};

// Finger opening (sum of both, m) below which the gripper counts as closing: fully open is
// 0.084, closed on a cube 0.040.
constexpr double kClosing = 0.06;

nlohmann::json vec3_json(const Eigen::Vector3d& p) { return {p.x(), p.y(), p.z()}; }

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Closed-loop rollouts of a saved policy with chosen execution settings (temperature, replanning, "
               "temporal ensembling), with a per-episode trace of how each episode ended"};
  std::string policy_path, out, tasks_arg = "lifelong", layout_arg = "narrow", gate_arg = "learned", newest,
      scenes_arg = "single";
  int episodes = 50, replan = 4, inference_steps = 0;
  double temperature = 1.0, ensemble = std::nan("");
  std::uint64_t seed = 0, first_seed = 0;
  bool verbose = false;
  app.add_option("--policy", policy_path, "policy checkpoint: a run's final_policy.safetensors (or a backbone)")->required();
  app.add_option("--out", out, "JSON report to write (atomically)")->required();
  app.add_option("--tasks", tasks_arg, "comma-separated task names, or 'lifelong' (the 10 lifelong tasks) or 'pretrain'");
  app.add_option("--episodes", episodes, "episodes per task")->check(CLI::PositiveNumber);
  app.add_option("--temperature", temperature, "scale of the action sampler's initial noise (1: the learned "
                 "distribution, 0: from the prior's mean)")->check(CLI::Range(0.0, 10.0));
  CLI::Option* replan_opt = app.add_option("--replan", replan, "actions executed from each predicted chunk before the next query")
                                ->check(CLI::PositiveNumber);
  app.add_option("--ensemble", ensemble, "temporal ensembling instead of --replan: query at every step and execute "
                 "the mean of the chunks covering it, a chunk predicted a steps ago weighted exp(-m a) (e.g. 0.1)")
      ->check(CLI::Range(-50.0, 50.0))
      ->excludes(replan_opt);
  app.add_option("--seed", seed, "seed of the action sampler");
  CLI::Option* first_seed_opt = app.add_option("--first-seed", first_seed, "episode seeds from this one upwards for every task (default: the "
                 "stream's, 500000 + 1000 i for task i of the canonical lifelong order)");
  app.add_option("--layout", layout_arg, "initial-state spread: narrow (the default of every run) or wide");
  app.add_option("--inference-steps", inference_steps, "network evaluations per sampled chunk (default: the "
                 "policy's config, 10): the same learned flow integrated on a finer or coarser grid")
      ->check(CLI::PositiveNumber);
  app.add_option("--gate-alpha", gate_arg, "dual LoRA: the gate's alpha at every layer, learned (default), 0 (the "
                 "short-term pathway alone), 1 (the long-term one alone) or oracle (1 on every task but --newest, 0 "
                 "on it: the pathways in the roles the paper gives them)")
      ->check(CLI::IsMember({"learned", "0", "1", "oracle"}));
  app.add_option("--newest", newest, "--gate-alpha oracle: the task learned last (default: the last of --tasks)");
  app.add_option("--scenes", scenes_arg, "single (default) or multi: the scenes the tasks are set in (sim::SceneSet); "
                 "the policy's stream's")->check(CLI::IsMember({"single", "multi"}));
  app.add_flag("--verbose", verbose, "print every episode's trace");
  CLI11_PARSE(app, argc, argv);
  try {
    LVLA_CHECK(std::filesystem::exists(policy_path), "--policy '", policy_path, "' not found");
    const sim::LayoutSpread layout = sim::layout_spread_from_name(layout_arg);
    const std::vector<std::string> tasks = parse_task_list(tasks_arg);
    const std::vector<std::string> life = sim::task_names(sim::TaskSuite::Lifelong);
    const bool stream_seeds = first_seed_opt->count() == 0;
    for (const std::string& t : tasks)  // clear errors before any work
      LVLA_CHECK(!stream_seeds || std::find(life.begin(), life.end(), t) != life.end(), "--tasks: '", t,
                 "' is not a lifelong task, so it has no stream episode seeds; pass --first-seed");
    LVLA_CHECK(newest.empty() || gate_arg == "oracle", "--newest names the task an oracle gate gives the short-term "
               "pathway: pass --gate-alpha oracle too");
    if (gate_arg == "oracle" && newest.empty()) newest = tasks.back();
    LVLA_CHECK(gate_arg != "oracle" || std::find(tasks.begin(), tasks.end(), newest) != tasks.end(), "--newest '",
               newest, "' is not one of --tasks");
    const auto header = VlaPolicy<float>::read_checkpoint_header(policy_path);
    const PolicyConfig& pc = header.first;
    LVLA_CHECK(gate_arg == "learned" || pc.adapter.kind == AdapterKind::DualLora, "--gate-alpha ", gate_arg,
               " sets a dual-LoRA gate; ", policy_path, " has '", adapter_kind_name(pc.adapter.kind), "' adapters");
    LVLA_CHECK(replan <= pc.horizon, "--replan ", replan, ": the policy predicts chunks of ", pc.horizon, " actions");
    VlaPolicy<float> policy(pc, header.second, 0);
    policy.load(policy_path);
    policy.set_sampling_temperature(temperature);
    if (inference_steps > 0) policy.set_inference_steps(inference_steps);
    Rng rng(seed);
    PolicyWorkspace<float> ws;
    ChunkPolicy act = [&](const std::uint8_t* img, const std::string& text, const Vec<float>& st) {
      return policy.act(img, policy.encode_text(text), st, rng, ws);
    };
    const sim::EnvOptions eopt = env_options(pc, layout, sim::DrawerApproach::Gap, sim::scene_set_from_name(scenes_arg));
    char settings[128];
    if (std::isnan(ensemble)) std::snprintf(settings, sizeof settings, "temperature %g, replan %d", temperature, replan);
    else std::snprintf(settings, sizeof settings, "temperature %g, temporal ensemble m = %g", temperature, ensemble);
    std::printf("lvla_rollouts: %s, %zu task(s) x %d episodes, %s, %d inference steps\n", policy_path.c_str(),
                tasks.size(), episodes, settings, policy.inference_steps());

    nlohmann::json report;
    report["policy"] = policy_path;
    report["episodes"] = episodes;
    report["temperature"] = temperature;
    report["replan"] = std::isnan(ensemble) ? nlohmann::json(replan) : nlohmann::json(nullptr);
    report["ensemble"] = std::isnan(ensemble) ? nlohmann::json(nullptr) : nlohmann::json(ensemble);
    report["seed"] = seed;
    report["layout"] = layout_arg;
    report["inference_steps"] = policy.inference_steps();
    report["gate_alpha"] = gate_arg;
    if (gate_arg == "oracle") report["newest"] = newest;
    report["scenes"] = scenes_arg;
    report["tasks"] = nlohmann::json::array();
    double sr_sum = 0;
    const auto t_all = std::chrono::steady_clock::now();
    for (std::size_t ti = 0; ti < tasks.size(); ++ti) {
      const std::string& task = tasks[ti];
      ws.adapters.gate_override = gate_arg == "learned" ? std::nan("")
                                  : gate_arg == "oracle" ? (task == newest ? 0.0 : 1.0)
                                                         : std::stod(gate_arg);
      const auto pos = std::find(life.begin(), life.end(), task);
      const std::uint64_t base = stream_seeds ? 500000 + 1000 * static_cast<std::uint64_t>(pos - life.begin()) : first_seed;
      // one Env for the task's episodes (as the stream evaluates them); the hook opens a new
      // trace at the first step of each episode and keeps the latest state as its end state
      std::vector<Trace> traces;
      FrameHook hook = [&](const sim::Env& env, int step) {
        if (step == 0) traces.emplace_back();
        Trace& cur = traces.back();
        const sim::Scene& s = env.scene();
        const mjData* d = env.data();
        for (int o = 0; o < kCubes; ++o) {
          const auto obj = static_cast<sim::Object>(o);
          cur.max_z[o] = std::max(cur.max_z[o], s.object_pos(d, obj).z());
          if (s.grasped(d, obj)) {
            ++cur.grasp_steps[o];
            if (cur.first_grasp[o] < 0) cur.first_grasp[o] = step + 1;
          }
        }
        cur.drawer_max = std::max(cur.drawer_max, s.drawer_pos(d));
        if (cur.close_step < 0 && s.finger_qpos(d).sum() < kClosing) {
          cur.close_step = step + 1;
          cur.close_tcp = s.tcp_pos(d);
          double best = 1e9;
          for (int o = 0; o < kCubes; ++o) {
            const Eigen::Vector3d off = cur.close_tcp - s.object_pos(d, static_cast<sim::Object>(o));
            if (off.norm() < best) best = off.norm(), cur.close_cube = o, cur.close_offset = off;
          }
        }
        if (cur.lamp_step < 0 && env.task_state().lamp_on) cur.lamp_step = step + 1;
        cur.steps = step + 1;
        for (int o = 0; o < sim::kNumObjects; ++o) cur.end_pos[o] = s.object_pos(d, static_cast<sim::Object>(o));
        cur.end_tcp = s.tcp_pos(d);
        cur.end_drawer = s.drawer_pos(d);
        cur.end_door = s.door_angle(d);
      };
      std::vector<std::uint64_t> seeds;
      for (int e = 0; e < episodes; ++e) seeds.push_back(base + static_cast<std::uint64_t>(e));
      const auto t0 = std::chrono::steady_clock::now();
      const std::vector<bool> success = evaluate_episodes(act, task, seeds, replan, eopt, hook, ensemble);
      LVLA_CHECK(traces.size() == seeds.size(), "lvla_rollouts: ", traces.size(), " traces for ", seeds.size(), " episodes");
      nlohmann::json jt;
      jt["task"] = task;
      jt["episodes"] = nlohmann::json::array();
      int ok = 0, never_grasped = 0, never_lifted = 0, lifted = 0;
      for (std::size_t e = 0; e < seeds.size(); ++e) {
        Trace& cur = traces[e];
        cur.seed = seeds[e];
        cur.success = success[e];
        bool any_grasp = false, any_lift = false;
        for (int o = 0; o < kCubes; ++o) {
          any_grasp = any_grasp || cur.grasp_steps[o] > 0;
          any_lift = any_lift || cur.max_z[o] > sim::kLiftedHeight;
        }
        ok += cur.success ? 1 : 0;
        if (!cur.success) {
          if (!any_grasp) ++never_grasped;
          else if (!any_lift) ++never_lifted;
          else ++lifted;
        }
        nlohmann::json end;
        for (int o = 0; o < sim::kNumObjects; ++o) end[sim::object_name(static_cast<sim::Object>(o))] = vec3_json(cur.end_pos[o]);
        end["tcp"] = vec3_json(cur.end_tcp);
        end["drawer"] = cur.end_drawer;
        end["door"] = cur.end_door;
        nlohmann::json je;
        je["seed"] = cur.seed;
        je["success"] = cur.success;
        je["steps"] = cur.steps;
        for (int o = 0; o < kCubes; ++o) {
          const char* name = sim::object_name(static_cast<sim::Object>(o));
          je["cubes"][name] = {{"max_z", cur.max_z[o]}, {"grasp_steps", cur.grasp_steps[o]}, {"first_grasp_step", cur.first_grasp[o]}};
        }
        je["drawer_max"] = cur.drawer_max;
        if (cur.close_step >= 0)
          je["first_close"] = {{"step", cur.close_step}, {"tcp", vec3_json(cur.close_tcp)},
                               {"nearest_cube", sim::object_name(static_cast<sim::Object>(cur.close_cube))},
                               {"tcp_minus_cube", vec3_json(cur.close_offset)}};
        else
          je["first_close"] = nullptr;
        je["lamp_on_step"] = cur.lamp_step;
        je["end"] = end;
        jt["episodes"].push_back(je);
        if (verbose) {
          std::printf("  %s episode %llu: %s after %d steps;", task.c_str(), static_cast<unsigned long long>(cur.seed),
                      cur.success ? "success" : "failure", cur.steps);
          for (int o = 0; o < kCubes; ++o)
            if (cur.grasp_steps[o] > 0)
              std::printf(" %s grasped for %d steps from step %d, max height %.3f m;", sim::object_name(static_cast<sim::Object>(o)),
                          cur.grasp_steps[o], cur.first_grasp[o], cur.max_z[o]);
            else if (cur.max_z[o] > sim::kCubeHalf + 0.005)
              std::printf(" %s not grasped, tipped or pushed to %.3f m;", sim::object_name(static_cast<sim::Object>(o)), cur.max_z[o]);
          std::printf(" drawer %.3f m, lamp %s\n", cur.end_drawer, cur.lamp_step >= 0 ? "on" : "off");
        }
      }
      const double sr = static_cast<double>(ok) / episodes;
      sr_sum += sr;
      jt["success_rate"] = sr;
      jt["failures"] = {{"no_cube_grasped", never_grasped}, {"grasped_not_lifted", never_lifted}, {"lifted", lifted}};
      jt["seconds"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      report["tasks"].push_back(jt);
      std::printf("  %-42s success %5.1f%%  failures: %2d no cube grasped, %2d grasped but not lifted, %2d lifted\n",
                  task.c_str(), 100 * sr, never_grasped, never_lifted, lifted);
      std::fflush(stdout);
      report["mean_success_rate"] = sr_sum / static_cast<double>(ti + 1);
      write_text_atomic(out, report.dump(2));  // after every task: an interrupted call keeps what it measured
    }
    std::printf("lvla_rollouts: mean success %.1f%% over %zu task(s) in %s; report in %s\n",
                100 * sr_sum / static_cast<double>(tasks.size()), tasks.size(),
                format_duration(std::chrono::duration<double>(std::chrono::steady_clock::now() - t_all).count()).c_str(),
                out.c_str());
    return 0;
  } catch (const Error& e) {
    std::cerr << "\nlvla_rollouts: " << e.what() << "\n";
    return 2;
  } catch (const nlohmann::json::exception& e) {
    std::cerr << "\nlvla_rollouts: bad checkpoint metadata: " << e.what() << "\n";
    return 2;
  }
}
