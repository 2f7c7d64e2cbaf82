// Do a backbone's frozen prefix features hold where the objects are, and how precisely? A
// pick-and-place policy whose grasp lands 4 cm beside the cube either cannot read the cube's
// position from h_pre (the decoder attends to nothing better) or reads it and still misplaces the
// grasp. lvla_position_probe tells the two apart with linear probes: for many initial states of
// each task (optionally after some steps of the scripted expert, with the arm in the view) it
// fits a ridge regression (tools/linear_probe.hpp) from one set of features to the
// objects' table positions (x, y) and reports the held-out error in centimetres:
//   pixels              the camera image itself (every byte / 255): what a linear read-out of the
//                       raw input achieves;
//   patch_tokens        the prefix encoder's input, patch embedding + position embedding of the
//                       image tokens, flattened;
//   h_pre_tokens        the frozen h_pre's image tokens, flattened: what the action decoder sees;
//   h_pre_mean          their mean (one C-vector, position pooled away except through content);
//   random_h_pre_tokens h_pre's image tokens of the same architecture at random initialisation
//                       (the control: what the architecture alone keeps).
// Against the baseline of predicting the training mean (the layout's own spread). Each task is
// probed on its own (one layout); splits 60 / 20 / 20 (train / choose the penalty / test).
// With --scenes multi each task is set in its scene of the multi-scene suite, and only the objects
// that scene has are probed (the others are out of sight: their error is null in the report and
// the means over tasks are over the tasks that have the object). Writes a JSON report atomically.
#include <CLI/CLI.hpp>

#include <cstdio>
#include <iostream>
#include <sstream>

#include "linear_probe.hpp"
#include "pipeline.hpp"

using namespace lvla;
using namespace lvla_pipeline;

namespace {

constexpr int kFeatureSets = 5;
const char* const kFeatureNames[kFeatureSets] = {"pixels", "patch_tokens", "h_pre_tokens", "h_pre_mean",
                                                 "random_h_pre_tokens"};

// Frozen image-token features of one observation: x_pre's and h_pre's image rows, flattened.
void prefix_features(const VlaPolicy<float>& policy, const std::uint8_t* images, const TextTokens& text,
                     PolicyWorkspace<float>& ws, Eigen::Ref<Eigen::RowVectorXd> patch_tokens,
                     Eigen::Ref<Eigen::RowVectorXd> h_tokens, Eigen::RowVectorXd* h_mean) {
  Mat<float> h;
  std::vector<unsigned char> valid;
  Vec<float> context;
  policy.make_prefix_cache(images, text, h, valid, context, ws);
  const PolicyConfig& pc = policy.config();
  const Index ti = pc.image_tokens(), c = pc.width;
  for (Index i = 0; i < ti; ++i) {
    h_tokens.segment(i * c, c) = h.row(i).cast<double>();
    patch_tokens.segment(i * c, c) = ws.x_pre.row(i).cast<double>();
  }
  if (h_mean) *h_mean = h.topRows(ti).colwise().mean().cast<double>();
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Linear probes of a backbone's frozen prefix features for the objects' table positions: held-out "
               "error (cm) from the pixels, the patch tokens, h_pre's image tokens and their mean, and the same "
               "architecture at random initialisation"};
  std::string backbone, out, tasks_arg = "lifelong", layout_arg = "narrow", scenes_arg = "single";
  int states = 400, expert_steps = 0;
  std::uint64_t seed = 0, first_seed = 700000;
  app.add_option("--policy,--backbone", backbone, "a backbone (from lvla_pretrain) or a run's final_policy.safetensors "
                 "(--backbone is the older name)")->required();
  app.add_option("--out", out, "JSON report to write (atomically)")->required();
  app.add_option("--tasks", tasks_arg, "comma-separated task names, or 'lifelong' (the 10 lifelong tasks) or 'pretrain'");
  app.add_option("--states", states, "initial states per task (split 60 / 20 / 20 into training, penalty choice and "
                 "test; at least 10)")->check(CLI::Range(10, 100000));
  app.add_option("--expert-steps", expert_steps, "run the scripted expert this many control steps from each initial "
                 "state before taking the observation (0: the initial view, the arm at home; the positions are the "
                 "objects' at that step)")->check(CLI::NonNegativeNumber);
  app.add_option("--first-seed", first_seed, "episode seeds: first_seed + 1000 i + e for task i of the list (by "
                 "default away from the demonstrations' and the stream evaluation's 500000 + 1000 i)");
  app.add_option("--seed", seed, "seed of the splits and of the random-initialisation control");
  app.add_option("--layout", layout_arg, "initial-state spread: narrow (the default of every run) or wide");
  app.add_option("--scenes", scenes_arg, "single (default) or multi: the scenes the tasks are set in (sim::SceneSet); "
                 "multi probes only the objects each task's scene has");
  CLI11_PARSE(app, argc, argv);
  try {
    LVLA_CHECK(std::filesystem::exists(backbone), "--policy '", backbone, "' not found: run lvla_pretrain first");
    const sim::LayoutSpread layout = sim::layout_spread_from_name(layout_arg);
    const sim::SceneSet scenes = sim::scene_set_from_name(scenes_arg);
    const std::vector<std::string> tasks = parse_task_list(tasks_arg);

    const auto header = VlaPolicy<float>::read_checkpoint_header(backbone);
    const PolicyConfig& pc = header.first;
    VlaPolicy<float> policy(pc, header.second, 0);
    policy.load(backbone);
    VlaPolicy<float> random_policy(pc, header.second, seed + 1);  // same architecture, untrained
    PolicyWorkspace<float> ws, ws_random;
    const sim::EnvOptions eopt = env_options(pc, layout, sim::DrawerApproach::Gap, scenes);
    const Index ti = pc.image_tokens(), c = pc.width;
    const Index pixel_dim = pc.cameras * pc.image_size * pc.image_size * 3;
    const Index dims[kFeatureSets] = {pixel_dim, ti * c, ti * c, c, ti * c};
    std::printf("lvla_position_probe: %s (%lld image tokens x %lld), scenes %s, %zu task(s) x %d states, expert steps "
                "%d\n", backbone.c_str(), static_cast<long long>(ti), static_cast<long long>(c), scenes_arg.c_str(),
                tasks.size(), states, expert_steps);

    nlohmann::json report;
    report["backbone"] = backbone;
    report["states"] = states;
    report["expert_steps"] = expert_steps;
    report["first_seed"] = first_seed;
    report["seed"] = seed;
    report["layout"] = layout_arg;
    report["scenes"] = scenes_arg;
    report["features"] = nlohmann::json::array();
    for (int f = 0; f < kFeatureSets; ++f) report["features"].push_back({{"name", kFeatureNames[f]}, {"dim", dims[f]}});
    report["objects"] = nlohmann::json::array();
    for (int o = 0; o < sim::kNumObjects; ++o) report["objects"].push_back(sim::object_name(static_cast<sim::Object>(o)));
    report["tasks"] = nlohmann::json::array();

    // summed over the tasks that have the object, per feature set (and the baseline, index
    // kFeatureSets) and object: RMSE (cm); per axis (x: away from the robot, towards the camera; y:
    // across), over the cubes the task's scene has
    Mat<double> rmse_sum = Mat<double>::Zero(kFeatureSets + 1, sim::kNumObjects);
    Mat<double> axis_sum = Mat<double>::Zero(kFeatureSets + 1, 2);
    std::vector<int> object_tasks(sim::kNumObjects, 0);
    int cube_tasks = 0;
    const auto t_all = std::chrono::steady_clock::now();
    for (std::size_t ti_task = 0; ti_task < tasks.size(); ++ti_task) {
      const std::string& task = tasks[ti_task];
      const auto t0 = std::chrono::steady_clock::now();
      sim::Env env(task, eopt);
      // the objects on this task's table: all of them, or those of its scene
      std::vector<int> present;
      for (int o = 0; o < sim::kNumObjects; ++o)
        if (scenes == sim::SceneSet::Single || sim::multi_scene_of(task).objects[static_cast<std::size_t>(o)])
          present.push_back(o);
      const Index np = static_cast<Index>(present.size());
      LVLA_CHECK(np > 0, "lvla_position_probe: task '", task, "' has no free object on its table");
      std::vector<Index> cube_cols;  // present-object indices of the cubes
      for (Index k = 0; k < np; ++k)
        if (present[static_cast<std::size_t>(k)] <= static_cast<int>(sim::Object::BlueCube)) cube_cols.push_back(k);
      Mat<double> X[kFeatureSets];
      for (int f = 0; f < kFeatureSets; ++f) X[f].resize(states, dims[f]);
      Mat<double> Y(states, 2 * np);  // (x, y) per present object, cm
      for (int e = 0; e < states; ++e) {
        sim::Observation obs = env.reset(first_seed + 1000 * static_cast<std::uint64_t>(ti_task) + static_cast<std::uint64_t>(e));
        sim::ScriptedExpert expert;
        for (int k = 0; k < expert_steps; ++k) {
          sim::StepResult r = env.step(expert.act(env));
          obs = std::move(r.obs);
          if (r.done) break;
        }
        const std::vector<std::uint8_t> img = observation_images(obs);
        for (Index j = 0; j < pixel_dim; ++j) X[0](e, j) = img[static_cast<std::size_t>(j)] / 255.0;
        const TextTokens text = policy.encode_text(env.instruction());
        Eigen::RowVectorXd mean;
        prefix_features(policy, img.data(), text, ws, X[1].row(e), X[2].row(e), &mean);
        X[3].row(e) = mean;
        Eigen::RowVectorXd unused(ti * c);
        prefix_features(random_policy, img.data(), text, ws_random, unused, X[4].row(e), nullptr);
        const Eigen::VectorXd xy = object_table_xy(env);
        for (Index k = 0; k < np; ++k) Y.row(e).segment(2 * k, 2) = 100 * xy.segment(2 * present[static_cast<std::size_t>(k)], 2).transpose();
      }
      // one random split per task
      Rng rng = Rng(seed).fork(1 + ti_task);
      const std::vector<int> split = three_way_split(static_cast<std::size_t>(states), rng);
      std::vector<Index> test_rows, train_rows;
      for (std::size_t i = 0; i < split.size(); ++i) {
        if (split[i] == 2) test_rows.push_back(static_cast<Index>(i));
        else train_rows.push_back(static_cast<Index>(i));
      }
      Mat<double> Yt(static_cast<Index>(test_rows.size()), Y.cols());
      for (std::size_t i = 0; i < test_rows.size(); ++i) Yt.row(static_cast<Index>(i)) = Y.row(test_rows[i]);
      Eigen::RowVectorXd train_mean = Eigen::RowVectorXd::Zero(Y.cols());
      for (Index r : train_rows) train_mean += Y.row(r);
      train_mean /= static_cast<double>(train_rows.size());
      const Mat<double> base_pred = train_mean.replicate(Yt.rows(), 1);

      nlohmann::json tj;
      tj["task"] = task;
      tj["test_states"] = test_rows.size();
      const bool has_cubes = !cube_cols.empty();
      auto cube_axes = [&](const Vec<double>& per_column_mse) {  // RMS over the present cubes, per axis
        Eigen::Vector2d a = Eigen::Vector2d::Zero();
        for (int k = 0; k < 2; ++k) {
          for (Index j : cube_cols) a[k] += per_column_mse[2 * j + k];
          a[k] = has_cubes ? std::sqrt(a[k] / static_cast<double>(cube_cols.size())) : 0.0;
        }
        return a;
      };
      // per object in sim::Object order: the RMSE, null for an object the scene does not have
      auto per_object = [&](const Vec<double>& rmse) {
        nlohmann::json j = nlohmann::json::array();
        for (int o = 0; o < sim::kNumObjects; ++o) j.push_back(nullptr);
        for (Index k = 0; k < np; ++k) j[static_cast<std::size_t>(present[static_cast<std::size_t>(k)])] = rmse[k];
        return j;
      };
      auto record = [&](const char* name, int row, const Vec<double>& rmse, const Eigen::Vector2d& axes,
                        double lambda_rel) {
        nlohmann::json j = {{"rmse_cm", per_object(rmse)}};
        j["cubes_rmse_x_cm"] = has_cubes ? nlohmann::json(axes[0]) : nlohmann::json(nullptr);
        j["cubes_rmse_y_cm"] = has_cubes ? nlohmann::json(axes[1]) : nlohmann::json(nullptr);
        if (lambda_rel >= 0) j["lambda_rel"] = lambda_rel;
        tj[name] = j;
        for (Index k = 0; k < np; ++k) rmse_sum(row, present[static_cast<std::size_t>(k)]) += rmse[k];
        if (has_cubes) axis_sum.row(row) += axes.transpose();
      };
      const Vec<double> base = grouped_mse(base_pred, Yt, 2).array().sqrt();
      record("baseline", kFeatureSets, base, cube_axes(grouped_mse(base_pred, Yt, 1)), -1);
      for (int f = 0; f < kFeatureSets; ++f) {
        const ProbeResult pr = fit_ridge_probe(X[f], Y, split);
        const Vec<double> rmse = grouped_mse(pr.test_pred, Yt, 2).array().sqrt();
        record(kFeatureNames[f], f, rmse, cube_axes(grouped_mse(pr.test_pred, Yt, 1)), pr.lambda_rel);
      }
      for (Index k = 0; k < np; ++k) ++object_tasks[static_cast<std::size_t>(present[static_cast<std::size_t>(k)])];
      if (has_cubes) ++cube_tasks;
      report["tasks"].push_back(tj);
      const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      auto cubes = [&](const char* name) {  // "r g b" RMSE, "-" for a cube the scene does not have
        std::string s;
        for (int o = 0; o < 3; ++o) {
          const nlohmann::json& v = tj[name]["rmse_cm"][static_cast<std::size_t>(o)];
          char buf[32] = "-";
          if (!v.is_null()) std::snprintf(buf, sizeof buf, "%.2f", v.get<double>());
          s += (o ? " " : "") + std::string(buf);
        }
        return s;
      };
      std::printf("  %-44s cubes r/g/b RMSE (cm): baseline %s, h_pre tokens %s, pixels %s (%.1f s)\n", task.c_str(),
                  cubes("baseline").c_str(), cubes("h_pre_tokens").c_str(), cubes("pixels").c_str(), secs);
      std::fflush(stdout);
    }
    nlohmann::json summary, summary_axes;
    std::printf("\nHeld-out position error (RMSE of (x, y), cm) over %zu task(s), each object's the mean over the tasks "
                "that have it; the cubes' per axis (x away from the robot, y across; -: no task has it):\n\n",
                tasks.size());
    std::printf("| features | red_cube | green_cube | blue_cube | plate | basket | cubes, x | cubes, y |\n"
                "|---|---|---|---|---|---|---|---|\n");
    for (int f = 0; f <= kFeatureSets; ++f) {
      const char* name = f < kFeatureSets ? kFeatureNames[f] : "baseline (training mean)";
      std::printf("| %s |", name);
      nlohmann::json row = nlohmann::json::array();
      for (int o = 0; o < sim::kNumObjects; ++o) {
        const int n = object_tasks[static_cast<std::size_t>(o)];
        if (n == 0) {
          std::printf(" - |");
          row.push_back(nullptr);
        } else {
          std::printf(" %.2f |", rmse_sum(f, o) / n);
          row.push_back(rmse_sum(f, o) / n);
        }
      }
      const char* key = f < kFeatureSets ? kFeatureNames[f] : "baseline";
      if (cube_tasks == 0) {
        std::printf(" - | - |\n");
        summary_axes[key] = nullptr;
      } else {
        const double x = axis_sum(f, 0) / cube_tasks, y = axis_sum(f, 1) / cube_tasks;
        std::printf(" %.2f | %.2f |\n", x, y);
        summary_axes[key] = {x, y};
      }
      summary[key] = row;
    }
    report["mean_rmse_cm"] = summary;
    report["mean_cubes_rmse_xy_cm"] = summary_axes;
    report["tasks_per_object"] = object_tasks;
    write_text_atomic(out, report.dump(1) + "\n");
    std::printf("\nlvla_position_probe: done in %s. Report in %s\n",
                format_duration(std::chrono::duration<double>(std::chrono::steady_clock::now() - t_all).count()).c_str(),
                out.c_str());
  } catch (const std::exception& e) {
    std::cerr << "lvla_position_probe: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
