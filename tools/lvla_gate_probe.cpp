// Can the dual LoRA's gate tell the tasks apart from what it is given? Its context is the pooled
// frozen prefix c = Pool(stopgrad(E_pre)) of the camera images and the instruction (eq. 5), and
// nothing trains it to separate tasks. If tasks share one scene, c differs between tasks only by
// the words and the objects' positions; in LIBERO-10, and in our multi-scene suite, the scene
// itself differs. lvla_gate_probe measures how much task identity c carries, on observations
// along the scripted expert's episodes (what the gate sees in a rollout):
//   context                 the gate's context with the task's own instruction;
//   context_one_instruction the context with one instruction (the first task's) for every task:
//                           what the scene and the layout alone say;
//   gate_alpha              with a dual-LoRA policy (a run's final policy), the learned gate's
//                           per-layer alpha on the context: what the gate makes of it (the
//                           report also has each task's mean alpha per adapted layer, the
//                           figure of tools/plot_gate_alpha.py).
// For each it fits a linear probe of the task (ridge regression on one-hot labels, argmax;
// tools/linear_probe.hpp; splits 60 / 20 / 20 per task) and reports the held-out accuracy with
// its Wilson interval, the accuracy at telling the scene (the multi-scene suite), and the share of
// the features' variance that the task means explain (between-task over total: 0 when every task
// looks alike on average, 1 when the samples of a task coincide).
// Writes a JSON report atomically.
#include <CLI/CLI.hpp>

#include <iostream>
#include <memory>
#include <sstream>

#include "linear_probe.hpp"
#include "lvla/lifelong/intervals.hpp"
#include "pipeline.hpp"

using namespace lvla;
using namespace lvla_pipeline;

int main(int argc, char** argv) {
  CLI::App app{"Linear probes of task identity from the dual LoRA gate's context (the pooled frozen prefix), with "
               "the task's instruction and with one instruction for all, and from a learned gate's alphas"};
  std::string policy_path, out, tasks_arg = "lifelong", layout_arg = "narrow", scenes_arg = "single";
  int states = 100, max_expert_steps = 80;
  std::uint64_t seed = 0, first_seed = 900000;
  app.add_option("--policy", policy_path, "a backbone (from lvla_pretrain) or a run's final_policy.safetensors; a "
                 "dual-LoRA policy adds the gate_alpha probe")->required();
  app.add_option("--out", out, "JSON report to write (atomically)")->required();
  app.add_option("--tasks", tasks_arg, "comma-separated task names, or 'lifelong' (the 10 lifelong tasks) or 'pretrain'");
  app.add_option("--scenes", scenes_arg, "single (default) or multi: the scenes the tasks are set in (sim::SceneSet)")
      ->check(CLI::IsMember({"single", "multi"}));
  app.add_option("--states", states, "observations per task (split 60 / 20 / 20 into training, penalty choice and "
                 "test; at least 10)")->check(CLI::Range(10, 100000));
  app.add_option("--max-expert-steps", max_expert_steps, "each observation is taken after a uniformly drawn number "
                 "of the scripted expert's control steps in [0, this] from a fresh initial state (0: initial views "
                 "only)")->check(CLI::NonNegativeNumber);
  app.add_option("--first-seed", first_seed, "episode seeds: first_seed + 1000 i + e for task i of the list (away "
                 "from the demonstrations' and the stream evaluation's seeds)");
  app.add_option("--seed", seed, "seed of the splits and of the expert step counts");
  app.add_option("--layout", layout_arg, "initial-state spread: narrow (the default of every run) or wide");
  CLI11_PARSE(app, argc, argv);
  try {
    LVLA_CHECK(std::filesystem::exists(policy_path), "--policy '", policy_path, "' not found");
    const sim::LayoutSpread layout = sim::layout_spread_from_name(layout_arg);
    const sim::SceneSet scenes = sim::scene_set_from_name(scenes_arg);
    const std::vector<std::string> tasks = parse_task_list(tasks_arg);
    LVLA_CHECK(tasks.size() >= 2, "--tasks: a probe of task identity needs at least 2 tasks, got ", tasks.size());
    const std::unique_ptr<VlaPolicy<float>> loaded = VlaPolicy<float>::from_checkpoint(policy_path);
    VlaPolicy<float>& policy = *loaded;
    const PolicyConfig& pc = policy.config();
    const AdapterSet<float>* adapters = policy.adapters();
    const GateBank<float>* gate = adapters ? adapters->gate() : nullptr;
    PolicyWorkspace<float> ws;
    const sim::EnvOptions eopt = env_options(pc, layout, sim::DrawerApproach::Gap, scenes);
    const int T = static_cast<int>(tasks.size());
    const Index n = static_cast<Index>(T) * states;
    const Index dc = gate ? gate->config().context_dim : pc.width;
    std::vector<std::string> names = {"context", "context_one_instruction"};
    if (gate) names.push_back("gate_alpha");
    std::printf("lvla_gate_probe: %s, %s scene(s), %d task(s) x %d observations (after 0-%d expert steps)%s\n",
                policy_path.c_str(), scenes_arg.c_str(), T, states, max_expert_steps,
                gate ? ", with the learned gate" : "");
    std::fflush(stdout);

    std::vector<Mat<double>> X(names.size());
    X[0].resize(n, dc);
    X[1].resize(n, dc);
    if (gate) X[2].resize(n, gate->config().layers);
    std::vector<int> label(static_cast<std::size_t>(n));
    std::vector<std::string> scene_of(tasks.size(), "single");
    const TextTokens one_text = policy.encode_text(sim::Env(tasks.front(), eopt).instruction());
    Rng steps_rng = Rng(seed).fork(1000003);
    const auto t_all = std::chrono::steady_clock::now();
    for (int t = 0; t < T; ++t) {
      const auto t0 = std::chrono::steady_clock::now();
      sim::Env env(tasks[static_cast<std::size_t>(t)], eopt);
      if (scenes == sim::SceneSet::Multi) scene_of[static_cast<std::size_t>(t)] = sim::multi_scene_of(tasks[static_cast<std::size_t>(t)]).name;
      const TextTokens text = policy.encode_text(env.instruction());
      for (int e = 0; e < states; ++e) {
        const Index row = static_cast<Index>(t) * states + e;
        sim::Observation obs = env.reset(first_seed + 1000 * static_cast<std::uint64_t>(t) + static_cast<std::uint64_t>(e));
        sim::ScriptedExpert expert;
        const int k_steps = static_cast<int>(steps_rng.uniform_int(static_cast<std::uint64_t>(max_expert_steps) + 1));
        for (int k = 0; k < k_steps; ++k) {
          sim::StepResult r = env.step(expert.act(env));
          obs = std::move(r.obs);
          if (r.done) break;
        }
        const std::vector<std::uint8_t> img = observation_images(obs);
        Mat<float> h;
        std::vector<unsigned char> valid;
        Vec<float> ctx, ctx_one;
        policy.make_prefix_cache(img.data(), text, h, valid, ctx, ws);
        LVLA_CHECK(ctx.size() == dc, "the policy's context has ", ctx.size(), " features, expected ", dc);
        X[0].row(row) = ctx.transpose().cast<double>();
        policy.make_prefix_cache(img.data(), one_text, h, valid, ctx_one, ws);
        X[1].row(row) = ctx_one.transpose().cast<double>();
        if (gate) {
          const Mat<float> c = ctx.transpose();
          X[2].row(row) = gate->alpha(c).row(0).cast<double>();
        }
        label[static_cast<std::size_t>(row)] = t;
      }
      std::printf("  %-44s %d observations (%.1f s)\n", tasks[static_cast<std::size_t>(t)].c_str(), states,
                  std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
      std::fflush(stdout);
    }

    // the splits: 60 / 20 / 20 within each task
    std::vector<int> split(static_cast<std::size_t>(n));
    Rng split_rng = Rng(seed).fork(7);
    for (int t = 0; t < T; ++t) {
      const std::vector<int> task_split = three_way_split(static_cast<std::size_t>(states), split_rng);
      std::copy(task_split.begin(), task_split.end(), split.begin() + static_cast<std::ptrdiff_t>(t) * states);
    }
    const Mat<double> Y = one_hot(label, T);
    std::vector<Index> test_rows;
    for (Index i = 0; i < n; ++i)
      if (split[static_cast<std::size_t>(i)] == 2) test_rows.push_back(i);

    nlohmann::json report;
    report["policy"] = policy_path;
    report["scenes"] = scenes_arg;
    report["tasks"] = tasks;
    report["task_scenes"] = scene_of;
    report["states"] = states;
    report["max_expert_steps"] = max_expert_steps;
    report["first_seed"] = first_seed;
    report["seed"] = seed;
    report["layout"] = layout_arg;
    report["test_observations"] = test_rows.size();
    report["chance"] = 1.0 / T;
    if (gate) {
      // each task's mean alpha per adapted layer (gate layer i gates adapted layer i)
      AdapterSet<float>* set = policy.adapters();
      std::vector<std::string> layer_names;
      for (Index l = 0; l < set->size(); ++l) layer_names.push_back(set->layer(l).name());
      LVLA_CHECK(static_cast<Index>(layer_names.size()) == X[2].cols(), "the gate has ", X[2].cols(),
                 " layers but the policy ", layer_names.size(), " adapted layers");
      std::vector<std::vector<double>> means(static_cast<std::size_t>(T));
      for (int t = 0; t < T; ++t) {
        const Vec<double> m = X[2].middleRows(static_cast<Index>(t) * states, states).colwise().mean().transpose();
        means[static_cast<std::size_t>(t)].assign(m.data(), m.data() + m.size());
      }
      report["gate_layers"] = layer_names;
      report["gate_alpha_task_means"] = means;
    }
    report["probes"] = nlohmann::json::array();
    std::printf("\nTask identity from the gate's inputs: held-out accuracy of a linear probe (%zu test observations, "
                "chance %.1f %%)\n\n| features | dims | task accuracy (95 %% interval) | scene accuracy | variance share "
                "of the task means |\n|---|---|---|---|---|\n",
                test_rows.size(), 100.0 / T);
    for (std::size_t f = 0; f < names.size(); ++f) {
      const ProbeResult pr = fit_ridge_probe(X[f], Y, split);
      std::size_t right = 0, right_scene = 0;
      std::vector<std::vector<int>> confusion(static_cast<std::size_t>(T), std::vector<int>(static_cast<std::size_t>(T), 0));
      for (std::size_t i = 0; i < test_rows.size(); ++i) {
        Index pred = 0;
        pr.test_pred.row(static_cast<Index>(i)).maxCoeff(&pred);
        const int truth = label[static_cast<std::size_t>(test_rows[i])];
        right += pred == truth;
        right_scene += scene_of[static_cast<std::size_t>(pred)] == scene_of[static_cast<std::size_t>(truth)];
        ++confusion[static_cast<std::size_t>(truth)][static_cast<std::size_t>(pred)];
      }
      const Interval ci = wilson_interval(right, test_rows.size());
      const double acc = static_cast<double>(right) / static_cast<double>(test_rows.size());
      const double scene_acc = static_cast<double>(right_scene) / static_cast<double>(test_rows.size());
      const double share = class_variance_share(X[f], label, T);
      const bool multi = scenes == sim::SceneSet::Multi;
      char scene_cell[32] = "-";
      if (multi) std::snprintf(scene_cell, sizeof scene_cell, "%.1f", 100 * scene_acc);
      std::printf("| %s | %lld | %.1f [%.1f, %.1f] | %s | %.3f |\n", names[f].c_str(),
                  static_cast<long long>(X[f].cols()), 100 * acc, 100 * ci.lo, 100 * ci.hi, scene_cell, share);
      report["probes"].push_back({{"features", names[f]}, {"dims", X[f].cols()}, {"accuracy", acc},
                                  {"accuracy_interval", {ci.lo, ci.hi}},
                                  {"scene_accuracy", multi ? nlohmann::json(scene_acc) : nlohmann::json(nullptr)},
                                  {"task_variance_share", share}, {"lambda_rel", pr.lambda_rel},
                                  {"confusion", confusion}});
    }
    write_text_atomic(out, report.dump(1) + "\n");
    std::printf("\nlvla_gate_probe: done in %s. Report in %s\n",
                format_duration(std::chrono::duration<double>(std::chrono::steady_clock::now() - t_all).count()).c_str(),
                out.c_str());
  } catch (const std::exception& e) {
    std::cerr << "lvla_gate_probe: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
