// Why does a policy with a low training loss fail closed-loop? lvla_probe trains one method on
// one task from the pretrained backbone (as the first task of a stream) and, at a few points of
// training, separates the causes:
//   - fit:            flow-matching loss on the training demonstrations and on held-out ones;
//   - open loop:      the predicted chunk's error against the expert's actions on the states of
//                     held-out demonstrations (position in cm of TCP motion per step, rotation,
//                     gripper sign), with the true image and with the image of another
//                     demonstration at the same time step (no change: the policy ignores vision);
//   - closed loop:    success from the initial states of the training demonstrations and from
//                     fresh ones, for several replanning intervals.
// Writes a JSON report (atomically) and, optionally, the frames of failed episodes.
#include <CLI/CLI.hpp>

#include <iostream>
#include <sstream>

#include "pipeline.hpp"

using namespace lvla;
using namespace lvla_pipeline;

namespace {

struct OpenLoopError {
  double pos_cm = 0;     // mean |dx| of the executed actions, in cm of TCP motion
  double rot_deg = 0;    // mean |drot| per axis, degrees
  double grip_agree = 0; // fraction of steps whose gripper command has the expert's sign
  double loss = 0;       // flow-matching loss (fixed draws)
};

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Train one method on one lifelong task and separate why it fails closed-loop: fit, open-loop "
               "action error (with true and with mismatched images), closed-loop success on training and fresh "
               "initial states"};
  std::string task = "put_red_cube_in_basket", method = "joint", backbone, out, frames_dir, replan_arg = "4";
  std::string layout_arg = "narrow", drawer_arg = "gap";
  int demos = 10, heldout = 5, steps = 1200, batch = 16, episodes = 10, checkpoints = 3;
  double lr = 0;
  std::uint64_t seed = 0;
  bool adapt_prefix = false, blank_images = false;
  double temperature = 1.0, ema_decay = 0;
  bool ema_warmup = false;
  std::string lr_decay_arg = "none";
  app.add_option("--ema", ema_decay, "evaluate an exponential moving average of the trained weights with this "
                 "decay per step (e.g. 0.99; 0: the weights themselves)")
      ->check(CLI::Range(0.0, 0.9999));
  app.add_flag("--ema-warmup", ema_warmup, "warm the average's decay up, min(D, (1 + n) / (10 + n)) at step n "
               "(LearnerConfig::ema_warmup)");
  app.add_option("--lr-decay", lr_decay_arg, "none (constant rate after the warm-up) or cosine (to 0.1 of the rate "
                 "at the last of --steps)")->check(CLI::IsMember({"none", "cosine"}));
  app.add_option("--temperature", temperature, "scale of the initial noise of the action sampler at evaluation "
                 "(1: the learned distribution, 0: from the prior's mean)")
      ->check(CLI::Range(0.0, 10.0));
  app.add_flag("--blank-images", blank_images, "the no-vision control: train and evaluate on black images");
  app.add_flag("--adapt-prefix", adapt_prefix, "put the adapters on the prefix encoder too");
  app.add_option("--task", task, "lifelong (or pretraining) task name");
  app.add_option("--method", method, "learner method (its adapter and rates); joint, er, sft, ...");
  app.add_option("--backbone", backbone, "pretrained backbone checkpoint (from lvla_pretrain)")->required();
  app.add_option("--out", out, "JSON report to write (atomically)")->required();
  app.add_option("--demos", demos, "training demonstrations")->check(CLI::PositiveNumber);
  app.add_option("--heldout", heldout, "held-out demonstrations for the open-loop errors (at least 2: the "
                 "mismatched-image error takes another one's images)")->check(CLI::Range(2, 1000000));
  app.add_option("--steps", steps, "training steps")->check(CLI::PositiveNumber);
  app.add_option("--batch", batch, "samples per step")->check(CLI::PositiveNumber);
  app.add_option("--lr", lr, "learning rate of what the method trains (the LoRA adapters, the short-term pathway, or the backbone for sft; default the method's; dual LoRA: above eta_lg = 3e-4)")
      ->check(CLI::PositiveNumber);
  app.add_option("--episodes", episodes, "closed-loop episodes per initial-state set and replan value")
      ->check(CLI::PositiveNumber);
  app.add_option("--checkpoints", checkpoints, "evaluation points, evenly spaced over training")->check(CLI::PositiveNumber);
  app.add_option("--replan", replan_arg, "comma-separated replanning intervals to evaluate (actions per chunk)");
  app.add_option("--layout", layout_arg, "initial-state spread: narrow or wide");
  app.add_option("--drawer-approach", drawer_arg, drawer_approach_help())->check(CLI::IsMember({"gap", "contact"}));
  app.add_option("--frames", frames_dir, "write the agentview frames of the first failed fresh episode per checkpoint here");
  app.add_option("--seed", seed, "seed of data, training and evaluation");
  CLI11_PARSE(app, argc, argv);
  try {
    const std::vector<std::size_t> replans = parse_count_list(replan_arg, "--replan", 1);
    const sim::LayoutSpread layout = sim::layout_spread_from_name(layout_arg);
    sim::find_task(task);  // a clear error for a wrong name before any work
    LVLA_CHECK(std::filesystem::exists(backbone), "backbone checkpoint '", backbone, "' not found: run lvla_pretrain first");
    const auto header = VlaPolicy<float>::read_checkpoint_header(backbone);
    PolicyConfig pc = header.first;  // its cameras and image size
    const WordTokenizer& vocab = header.second;
    const sim::EnvOptions eopt = env_options(pc, layout, sim::drawer_approach_from_name(drawer_arg));
    std::printf("lvla_probe: %s on %s, %d demos (+%d held out), %d steps of %d, %d episodes per set\n", method.c_str(),
                task.c_str(), demos, heldout, steps, batch, episodes);
    std::vector<DemoEpisode> train_eps, held_eps;
    TaskData<float> train =
        collect_task_data(task, demos, seed * 1000003 + 17, pc.horizon, eopt, 0, true, &train_eps);
    TaskData<float> held =
        collect_task_data(task, heldout, seed * 1000003 + 400017, pc.horizon, eopt, 0, true, &held_eps);

    // --blank-images: the control without vision (black images in training and evaluation)
    const std::vector<std::uint8_t> black(static_cast<std::size_t>(pc.cameras * pc.image_size * pc.image_size * 3), 0);
    if (blank_images)
      for (TaskData<float>* d : {&train, &held})
        for (LifelongSample<float>& x : d->samples) x.images = black;

    LearnerConfig lc;
    lc.batch_current = batch;
    lc.batch_replay = batch;
    lc.seed = seed;
    const MethodSpec spec = method_spec(method);
    if (lr > 0) {
      if (spec.train_backbone) lc.lr_backbone = lr;
      else if (spec.adapter == AdapterKind::DualLora) lc.lr_short = lr;  // must stay above eta_lg (validated)
      else lc.lr_lora = lr;
    }
    lc.ema_decay = ema_decay;
    lc.ema_warmup = ema_warmup;
    if (lr_decay_arg == "cosine") lc.lr_decay_steps = steps;
    pc.adapt_prefix = adapt_prefix;
    PolicyLearner<float> L(spec, pc, vocab, lc, backbone);
    L.begin_task(train);
    L.policy().set_sampling_temperature(temperature);
    ChunkPolicy act = [&](const std::uint8_t* img, const std::string& text, const Vec<float>& st) {
      return L.predict(blank_images ? black.data() : img, text, st);
    };

    // The flow-matching loss of the current policy on `data` with draws fixed by `s`.
    auto data_loss = [&](const TaskData<float>& data, std::uint64_t s) {
      const VlaPolicy<float>& P = L.policy();
      Rng rng(s);
      PolicyWorkspace<float> ws;
      double sum = 0;
      Index n = 0;
      std::vector<PolicySample<float>> batch;
      auto flush = [&] {
        if (batch.empty()) return;
        const Index b = static_cast<Index>(batch.size());
        std::vector<double> times;
        P.scheduler().sample_times(rng, b, times);
        Mat<float> eps(b * pc.horizon, pc.action_dim), v, target;
        rng.fill_normal(eps);
        P.forward(batch, times, eps, v, target, ws);
        sum += static_cast<double>(mse_loss<float>(v, target, Vec<float>::Ones(b), nullptr, nullptr));
        n += b;
        batch.clear();
      };
      for (std::size_t i = 0; i < data.samples.size(); i += 3) {
        const LifelongSample<float>& x = data.samples[i];
        PolicySample<float> ps;
        ps.images = x.images.data();
        ps.text = P.encode_text(x.instruction);
        ps.state = x.state;
        ps.actions = x.actions;
        batch.push_back(std::move(ps));
        if (batch.size() == 16) flush();
      }
      flush();
      return sum / static_cast<double>(std::max<Index>(1, n));
    };
    // Open-loop error of the first `k` predicted actions against the expert's, on every other
    // step of each held-out demonstration; `mismatch` feeds the image of another demonstration
    // (the next one, same time step clamped to its length).
    auto open_loop = [&](std::size_t k, bool mismatch) {
      OpenLoopError e;
      long n = 0, g = 0;
      for (std::size_t d = 0; d < held_eps.size(); ++d) {
        const DemoEpisode& ep = held_eps[d];
        const DemoEpisode& other = held_eps[(d + 1) % held_eps.size()];
        for (std::size_t t = 0; t < ep.length; t += 2) {
          const LifelongSample<float>& x = held.samples[ep.first + t];
          const LifelongSample<float>& img = mismatch ? held.samples[other.first + std::min(t, other.length - 1)] : x;
          const Mat<float> chunk = act(img.images.data(), x.instruction, x.state);
          for (std::size_t j = 0; j < std::min<std::size_t>(k, static_cast<std::size_t>(chunk.rows())); ++j) {
            for (int a = 0; a < 3; ++a) e.pos_cm += 5.0 * std::abs(chunk(j, a) - x.actions(j, a));
            for (int a = 3; a < 6; ++a) e.rot_deg += 28.6479 * std::abs(chunk(j, a) - x.actions(j, a)) / 3.0;
            g += (chunk(j, 6) > 0) == (x.actions(j, 6) > 0) ? 1 : 0;
            ++n;
          }
        }
      }
      e.pos_cm /= std::max(1L, n);
      e.rot_deg /= std::max(1L, n);
      e.grip_agree = static_cast<double>(g) / std::max(1L, n);
      return e;
    };

    std::vector<std::uint64_t> train_seeds, fresh_seeds;
    for (int e = 0; e < episodes; ++e) {
      train_seeds.push_back(train_eps[static_cast<std::size_t>(e) % train_eps.size()].seed);
      fresh_seeds.push_back(seed * 1000003 + 800017 + static_cast<std::uint64_t>(e));
    }
    nlohmann::json report;
    report["task"] = task;
    report["method"] = method;
    report["demos"] = demos;
    report["heldout"] = heldout;
    report["steps"] = steps;
    report["batch"] = batch;
    report["episodes"] = episodes;
    report["seed"] = seed;
    report["layout"] = layout_arg;
    report["drawer_approach"] = drawer_arg;
    report["adapt_prefix"] = adapt_prefix;
    report["blank_images"] = blank_images;
    report["temperature"] = temperature;
    report["ema"] = ema_decay;
    report["ema_warmup"] = ema_warmup;
    report["lr_decay"] = lr_decay_arg;
    report["cameras"] = pc.cameras;
    report["lr"] = lr;
    report["backbone"] = backbone;
    report["train_samples"] = train.samples.size();
    report["checkpoints"] = nlohmann::json::array();
    // Harness check: the training demonstrations' own action chunks, fed back through the
    // evaluation loop from their initial states (queried every replan steps, as the policy is),
    // must reproduce the demonstrations; a policy cannot do better than this. Only with clean
    // demonstrations.
    {
      const int rp = static_cast<int>(replans.front());
      int ok = 0;
      for (const DemoEpisode& ep : train_eps) {
        std::size_t t = 0;
        const ChunkPolicy demo_chunks = [&](const std::uint8_t*, const std::string&, const Vec<float>&) {
          const Mat<float> c = train.samples[ep.first + std::min(t, ep.length - 1)].actions;
          t += static_cast<std::size_t>(rp);
          return c;
        };
        ok += evaluate_episodes(demo_chunks, task, {ep.seed}, rp, eopt)[0] ? 1 : 0;
      }
      report["demo_chunk_replay_success"] = static_cast<double>(ok) / static_cast<double>(train_eps.size());
      std::printf("  harness check: the demonstrations' own chunks (replan %d) succeed in %d of %zu episodes\n", rp, ok,
                  train_eps.size());
    }
    double avg = 0;
    const auto t0 = std::chrono::steady_clock::now();
    for (int s = 1; s <= steps; ++s) {
      const StepLosses l = L.train_step();
      avg = s == 1 ? l.total : 0.98 * avg + 0.02 * l.total;
      if (s % 50 == 0) {
        const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        std::printf("\r  step %5d/%d loss %.4f  %s", s, steps, avg, format_duration(el).c_str());
        std::fflush(stdout);
      }
      // at steps k * steps / checkpoints (k = 1 .. checkpoints), the last one at the end
      const bool at_checkpoint = (static_cast<long>(s) * checkpoints) / steps != (static_cast<long>(s - 1) * checkpoints) / steps;
      if (!at_checkpoint) continue;
      // --ema: evaluate the averaged weights, then put the trained ones back
      if (ema_decay > 0) L.swap_averaged_weights();
      std::printf("\n  checkpoint at step %d:\n", s);
      nlohmann::json c;
      c["step"] = s;
      c["train_loss_ema"] = avg;
      c["loss_train_demos"] = data_loss(train, 99);
      c["loss_heldout_demos"] = data_loss(held, 99);
      std::printf("    flow-matching loss: training demos %.4f, held-out demos %.4f\n", c["loss_train_demos"].get<double>(),
                  c["loss_heldout_demos"].get<double>());
      for (bool mismatch : {false, true}) {
        const OpenLoopError e = open_loop(replans.front(), mismatch);
        nlohmann::json j{{"pos_cm", e.pos_cm}, {"rot_deg", e.rot_deg}, {"grip_agree", e.grip_agree}};
        c[mismatch ? "open_loop_mismatched_image" : "open_loop"] = j;
        std::printf("    open loop, %s image: |dpos| %.3f cm/step, |drot| %.3f deg, gripper sign %.1f %%\n",
                    mismatch ? "another demo's" : "true", e.pos_cm, e.rot_deg, 100 * e.grip_agree);
      }
      for (std::size_t rp : replans) {
        bool frames_written = false;
        int frame = 0;
        std::string fdir;
        FrameHook hook;
        if (!frames_dir.empty()) {
          fdir = frames_dir + "/step" + std::to_string(s) + "_replan" + std::to_string(rp);
          hook = [&](const sim::Env& env, int step) {
            if (step % 5) return;
            const sim::CameraFrame f = env.render_agentview(128, 128);
            std::filesystem::create_directories(fdir + "/tmp");
            sim::write_png(fdir + "/tmp/" + sim::frame_file_name(frame++), f.rgb.data(), 128, 128);
          };
        }
        const std::vector<bool> tr = evaluate_episodes(act, task, train_seeds, static_cast<int>(rp), eopt);
        std::vector<bool> fr;
        for (std::uint64_t fs : fresh_seeds) {  // episode by episode: keep the frames of the first failure
          frame = 0;
          if (!fdir.empty()) std::filesystem::remove_all(fdir + "/tmp");
          const bool ok = evaluate_episodes(act, task, {fs}, static_cast<int>(rp), eopt, frames_written ? FrameHook{} : hook)[0];
          fr.push_back(ok);
          if (!ok && !fdir.empty() && !frames_written) {
            std::filesystem::rename(fdir + "/tmp", fdir + "/seed" + std::to_string(fs));
            frames_written = true;
          }
        }
        if (!fdir.empty()) std::filesystem::remove_all(fdir + "/tmp");
        const double sr_tr = static_cast<double>(std::count(tr.begin(), tr.end(), true)) / tr.size();
        const double sr_fr = static_cast<double>(std::count(fr.begin(), fr.end(), true)) / fr.size();
        c["closed_loop"].push_back({{"replan", rp}, {"sr_training_states", sr_tr}, {"sr_fresh_states", sr_fr}});
        std::printf("    closed loop, replan %zu: training initial states %.0f %%, fresh %.0f %%\n", rp, 100 * sr_tr,
                    100 * sr_fr);
        std::fflush(stdout);
      }
      if (ema_decay > 0) L.swap_averaged_weights();
      report["checkpoints"].push_back(c);
      write_text_atomic(out, report.dump(2));
    }
    std::printf("lvla_probe: report in %s\n", out.c_str());
    return 0;
  } catch (const Error& e) {
    std::cerr << "\nlvla_probe: " << e.what() << "\n";
    return 2;
  }
}
