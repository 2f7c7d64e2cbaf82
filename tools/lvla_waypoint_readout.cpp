// How well a policy whose actions carry the scripted expert's waypoint (the waypoint or
// delta_waypoint frame, PolicyConfig::action_frame) places it, from the demonstrations' own
// states: at chosen steps of every demonstration, the first action of the predicted chunk
// against the label. During a pick's approach the waypoint is the point above the cube, so the
// error and the slope of predicted on true waypoint (1: it follows the cube, 0: it ignores it)
// say whether the decoder finds the cube in the image at the start of an episode (every episode
// starts from the same arm pose, so only the image tells the layouts apart) or only later, when
// the arm's own path already points at it.
//
// Demonstrations come from held-out seeds by default (700000 + 1000 i for the i-th task of
// --tasks, the seeds lvla_position_probe uses), or from a lifelong stream's own training seeds
// (--stream-seed) or the backbone's pretraining seeds (--pretrain-seed). Writes a JSON report
// atomically.
#include <CLI/CLI.hpp>

#include <iostream>

#include "pipeline.hpp"

using namespace lvla;
using namespace lvla_pipeline;

namespace {

// Least-squares slope of y on x (NaN when x varies by less than 0.1 mm: a target that does not
// depend on the layout, such as a fixed handle).
double slope(const std::vector<double>& x, const std::vector<double>& y) {
  const double n = static_cast<double>(x.size());
  double mx = 0, my = 0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    mx += x[i] / n;
    my += y[i] / n;
  }
  double sxx = 0, sxy = 0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    sxx += (x[i] - mx) * (x[i] - mx);
    sxy += (x[i] - mx) * (y[i] - my);
  }
  return sxx > 1e-8 * n ? sxy / sxx : std::nan("");
}

double stddev(const std::vector<double>& x) {
  const double n = static_cast<double>(x.size());
  double m = 0, s = 0;
  for (double v : x) m += v / n;
  for (double v : x) s += (v - m) * (v - m) / n;
  return std::sqrt(s);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"How well a waypoint or delta_waypoint policy places the expert's waypoint at given steps of "
               "demonstrations: error and slope of the predicted on the true waypoint"};
  std::string policy_path, out, tasks_arg = "put_red_cube_in_basket,stack_green_on_red,put_blue_cube_on_plate,"
                                            "put_red_cube_in_drawer_and_close";
  std::string steps_arg = "0,5,10,15";
  int demos = 30;
  double temperature = 0.0;
  std::uint64_t stream_seed = 0, pretrain_seed = 0;
  app.add_option("--policy", policy_path, "policy checkpoint: a run's final_policy.safetensors or a backbone")->required();
  app.add_option("--out", out, "JSON report to write (atomically)")->required();
  app.add_option("--tasks", tasks_arg, "comma-separated task names, or 'lifelong' or 'pretrain' (default: the four "
                 "lifelong pick-and-place tasks)");
  app.add_option("--steps", steps_arg, "comma-separated steps of each demonstration to predict from");
  app.add_option("--demos", demos, "demonstrations per task")->check(CLI::PositiveNumber);
  app.add_option("--temperature", temperature, "the sampler's initial-noise scale (default 0: from the prior's mean, "
                 "so the prediction is deterministic)")->check(CLI::Range(0.0, 10.0));
  CLI::Option* stream_opt = app.add_option("--stream-seed", stream_seed, "use the demonstrations a lifelong stream of "
                                           "this seed trains on (canonical task order; lifelong tasks only)");
  app.add_option("--pretrain-seed", pretrain_seed, "use the demonstrations lvla_pretrain --seed of this value "
                 "trains on (pretraining tasks only)")->excludes(stream_opt);
  CLI11_PARSE(app, argc, argv);
  try {
    LVLA_CHECK(std::filesystem::exists(policy_path), "--policy '", policy_path, "' not found");
    const auto header = VlaPolicy<float>::read_checkpoint_header(policy_path);
    const PolicyConfig& pc = header.first;
    LVLA_CHECK(pc.action_frame == ActionFrame::Waypoint || pc.action_frame == ActionFrame::DeltaWaypoint, "--policy '",
               policy_path, "' has ", action_frame_name(pc.action_frame),
               " actions, which carry no waypoint; pass a policy of the waypoint or delta_waypoint frame");
    const Index col = pc.action_frame == ActionFrame::Waypoint ? 0 : 7;  // the waypoint's x entry
    const std::vector<std::string> tasks = parse_task_list(tasks_arg);
    const std::vector<std::string> life = sim::task_names(sim::TaskSuite::Lifelong);
    const std::vector<std::string> pre = sim::task_names(sim::TaskSuite::Pretrain);
    const bool from_stream = app.count("--stream-seed") > 0, from_pretrain = app.count("--pretrain-seed") > 0;
    std::vector<std::uint64_t> first_seeds;
    for (std::size_t i = 0; i < tasks.size(); ++i) {
      const std::vector<std::string>& suite = from_stream ? life : pre;
      const auto pos = std::find(suite.begin(), suite.end(), tasks[i]);
      LVLA_CHECK(!(from_stream || from_pretrain) || pos != suite.end(), "--tasks: '", tasks[i], "' is not a ",
                 from_stream ? "lifelong" : "pretraining", " task, so it has no ",
                 from_stream ? "--stream-seed" : "--pretrain-seed", " demonstrations");
      const std::uint64_t k = static_cast<std::uint64_t>(pos - suite.begin());
      first_seeds.push_back(from_stream     ? stream_demo_seed(stream_seed, k)
                            : from_pretrain ? pretrain_demo_seed(pretrain_seed, k)
                                            : 700000 + 1000 * static_cast<std::uint64_t>(i));
    }
    const std::vector<std::size_t> steps = parse_count_list(steps_arg, "--steps", 0);
    VlaPolicy<float> policy(pc, header.second, 0);
    policy.load(policy_path);
    policy.set_sampling_temperature(temperature);
    Rng rng(0);
    PolicyWorkspace<float> ws;
    std::printf("lvla_waypoint_readout: %s (%s actions), %zu task(s) x %d demonstrations, temperature %g\n",
                policy_path.c_str(), action_frame_name(pc.action_frame), tasks.size(), demos, temperature);

    nlohmann::json report;
    report["policy"] = policy_path;
    report["action_frame"] = action_frame_name(pc.action_frame);
    report["demos"] = demos;
    report["temperature"] = temperature;
    report["demo_seeds"] = from_stream ? "stream" : from_pretrain ? "pretrain" : "heldout";
    if (from_stream) report["stream_seed"] = stream_seed;
    if (from_pretrain) report["pretrain_seed"] = pretrain_seed;
    report["tasks"] = nlohmann::json::array();
    for (std::size_t ti = 0; ti < tasks.size(); ++ti) {
      std::vector<DemoEpisode> eps;
      const TaskData<float> d = collect_task_data(tasks[ti], demos, first_seeds[ti], pc.horizon,
                                                  env_options(pc, sim::LayoutSpread::Narrow), 0, false, &eps, 0.0,
                                                  pc.action_frame);
      nlohmann::json tj{{"task", tasks[ti]}, {"first_seed", first_seeds[ti]}, {"steps", nlohmann::json::array()}};
      for (std::size_t t : steps) {
        std::vector<double> lx, ly, px, py;
        double ex = 0, ey = 0;
        for (const DemoEpisode& ep : eps) {
          if (t >= ep.length) continue;  // the demonstration ended before
          const LifelongSample<float>& s = d.samples[ep.first + t];
          const Mat<float> c = policy.act(s.images.data(), policy.encode_text(s.instruction), s.state, rng, ws);
          lx.push_back(s.actions(0, col));
          ly.push_back(s.actions(0, col + 1));
          px.push_back(c(0, col));
          py.push_back(c(0, col + 1));
          ex += std::abs(px.back() - lx.back());
          ey += std::abs(py.back() - ly.back());
        }
        const std::size_t n = lx.size();
        nlohmann::json sj{{"step", t}, {"demos", n}};
        if (n > 0) {
          sj["abs_err_x_cm"] = 100 * ex / static_cast<double>(n);
          sj["abs_err_y_cm"] = 100 * ey / static_cast<double>(n);
          sj["slope_x"] = slope(lx, px);
          sj["slope_y"] = slope(ly, py);
          sj["label_sd_x_cm"] = 100 * stddev(lx);
          sj["label_sd_y_cm"] = 100 * stddev(ly);
          std::printf("  %-42s step %3zu (%2zu demos): |dx| %.2f cm, |dy| %.2f cm; slope x %5.2f, y %5.2f; true "
                      "waypoint's sd x %.2f, y %.2f cm\n",
                      tasks[ti].c_str(), t, n, sj["abs_err_x_cm"].get<double>(), sj["abs_err_y_cm"].get<double>(),
                      sj["slope_x"].get<double>(), sj["slope_y"].get<double>(), sj["label_sd_x_cm"].get<double>(),
                      sj["label_sd_y_cm"].get<double>());
        }
        tj["steps"].push_back(sj);
      }
      report["tasks"].push_back(tj);
    }
    write_text_atomic(out, report.dump(2));
    std::printf("lvla_waypoint_readout: report in %s\n", out.c_str());
    return 0;
  } catch (const Error& e) {
    std::cerr << "lvla_waypoint_readout: " << e.what() << "\n";
    return 2;
  }
}
