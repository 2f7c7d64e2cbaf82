// Tests of the lifelong learners on synthetic task streams: sequential fine-tuning forgets,
// replay-based methods (ER, LifelongVLA) retain, the gate's context standardisation and its
// per-task alphas, the weight average, the per-task learning-rate decay, eq. 4's gradient routing inside the learner, the frozen backbone stays bit-identical,
// the auxiliary loss against finite differences, Joint's sampling over the seen tasks,
// every method runs through the one interface, and invalid input.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <condition_variable>
#include <mutex>
#include <numeric>
#include <thread>

#include "lvla/lifelong/learner.hpp"
#include "lvla/lifelong/metrics.hpp"

using namespace lvla;

namespace {

constexpr int kTasks = 5;

PolicyConfig stream_policy() {
  PolicyConfig c;
  c.image_size = 8;
  c.patch = 4;
  c.max_text_tokens = 3;
  c.state_dim = 2;
  c.action_dim = 2;
  c.horizon = 2;
  c.width = 32;
  c.heads = 2;
  c.prefix_layers = 1;
  c.decoder_layers = 2;
  c.mlp_hidden = 64;
  c.scheduler.inference_steps = 5;
  c.adapter.lora.rank = 4;
  c.adapter.lora.alpha = 8;
  c.adapter.gate_projection_dim = 8;
  c.adapter.max_experts = kTasks;
  c.state_normalization = NormalizationKind::None;
  c.action_normalization = NormalizationKind::None;
  return c;
}

// Task k: a uniformly coloured image (its own hue, plus noise) and one shared instruction; the
// action is a task-specific direction, so the tasks' targets conflict wherever the policy does
// not tell the images apart.
std::vector<TaskData<float>> make_stream(Rng& rng, int per_task) {
  std::vector<TaskData<float>> tasks(kTasks);
  for (int k = 0; k < kTasks; ++k) {
    tasks[k].task_id = k;
    tasks[k].name = "synthetic_" + std::to_string(k);
    for (int i = 0; i < per_task; ++i) {
      LifelongSample<float> s;
      s.images.resize(8 * 8 * 3);
      for (int p = 0; p < 64; ++p)
        for (int ch = 0; ch < 3; ++ch) {
          const double base = 127.5 + 110.0 * std::cos(2.0 * M_PI * k / kTasks + ch * 2.1);
          s.images[p * 3 + ch] = static_cast<std::uint8_t>(std::clamp(base + rng.normal(0.0, 8.0), 0.0, 255.0));
        }
      s.instruction = "do the task";
      s.state = Vec<float>::Zero(2);
      s.state[0] = static_cast<float>(rng.normal(0.0, 0.1));
      s.actions = Mat<float>(2, 2);
      for (int h = 0; h < 2; ++h) {
        s.actions(h, 0) = static_cast<float>(0.8 * std::cos(2.0 * M_PI * k / kTasks));
        s.actions(h, 1) = static_cast<float>(0.8 * std::sin(2.0 * M_PI * k / kTasks));
      }
      tasks[k].samples.push_back(std::move(s));
    }
  }
  return tasks;
}

// Batches of 4 current + 4 replay samples and `quota` cached samples per task (the short tests).
LearnerConfig small_batches(std::size_t quota) {
  LearnerConfig cfg;
  cfg.batch_current = 4;
  cfg.batch_replay = 4;
  cfg.quota = quota;
  return cfg;
}

// The total loss of `steps` training steps on each of the first `n_tasks` tasks of a fresh learner.
std::vector<double> stream_losses(const char* method, const LearnerConfig& cfg, const WordTokenizer& tok,
                                  const std::vector<TaskData<float>>& tasks, int n_tasks, int steps) {
  PolicyLearner<float> l(method_spec(method), stream_policy(), tok, cfg);
  std::vector<double> out;
  for (int t = 0; t < n_tasks; ++t) {
    l.begin_task(tasks[static_cast<std::size_t>(t)]);
    for (int s = 0; s < steps; ++s) out.push_back(l.train_step().total);
    l.end_task();
  }
  return out;
}

double success_rate(PolicyLearner<float>& l, const TaskData<float>& task, int n) {
  int ok = 0;
  for (int i = 0; i < n; ++i) {
    const LifelongSample<float>& s = task.samples[static_cast<std::size_t>(i)];
    const Mat<float> a = l.predict(s.images.data(), s.instruction, s.state);
    ok += (a - s.actions).rowwise().norm().mean() < 0.35 ? 1 : 0;
  }
  return static_cast<double>(ok) / n;
}

// Both learners took one update from the weights `start`: b's is f times a's in every group
// that moved by more than weight decay alone (AdamW's step is linear in the rate), and differs
// from a's by far more than the tolerance (so the check tells f from 1).
void check_update_ratio(PolicyLearner<float>& a, PolicyLearner<float>& b, const std::vector<Eigen::VectorXd>& start,
                        double f) {
  int moved = 0;
  for (std::size_t g = 0; g < start.size(); ++g) {
    const Eigen::VectorXd da = a.policy().params().groups()[g].value.cast<double>() - start[g];
    const Eigen::VectorXd db = b.policy().params().groups()[g].value.cast<double>() - start[g];
    if (da.size() == 0 || da.cwiseAbs().maxCoeff() < 1e-5) continue;  // frozen, or moved by weight decay alone
    ++moved;
    // float rounding of the weights (about 1e-7 of their size) bounds how exactly the ratio shows
    const double tol = 1e-3 * da.cwiseAbs().maxCoeff() + 4e-7 * (1 + start[g].cwiseAbs().maxCoeff());
    CHECK((db - f * da).cwiseAbs().maxCoeff() < tol);
    CHECK((db - da).cwiseAbs().maxCoeff() > 10 * tol);
  }
  CHECK(moved > 0);
}

struct StreamResult {
  MetricsReport metrics;
  double alpha_current = 0, alpha_replay = 0;
  bool backbone_unchanged = false;
};

StreamResult run_stream(const std::string& method, const std::vector<TaskData<float>>& tasks, int steps) {
  LearnerConfig cfg;
  cfg.batch_current = 8;
  cfg.batch_replay = 8;
  cfg.memory = 40;
  cfg.quota = 10;
  cfg.lr_backbone = 1e-3;
  cfg.lr_lora = 3e-3;
  cfg.lr_short = 3e-3;
  cfg.lr_long = 1e-3;
  cfg.lr_gate = 3e-2;
  cfg.seed = 17;
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  auto learner = make_learner<float>(method, stream_policy(), tok, cfg);
  AccuracyMatrix acc(kTasks);
  StreamResult r;
  int alpha_n_cur = 0, alpha_n_rep = 0;
  for (int t = 0; t < kTasks; ++t) {
    learner->begin_task(tasks[static_cast<std::size_t>(t)]);
    for (int s = 0; s < steps; ++s) {
      learner->train_step();
      if (t == kTasks - 1 && s >= steps - 20)
        for (auto& a : learner->last_step_alphas()) {
          (a.second ? r.alpha_replay : r.alpha_current) += a.first;
          (a.second ? alpha_n_rep : alpha_n_cur) += 1;
        }
    }
    learner->end_task();
    for (int i = 0; i <= t; ++i) acc.set(t, i, success_rate(*learner, tasks[static_cast<std::size_t>(i)], 10));
  }
  if (alpha_n_cur) r.alpha_current /= alpha_n_cur;
  if (alpha_n_rep) r.alpha_replay /= alpha_n_rep;
  r.metrics = compute_metrics(acc);
  r.backbone_unchanged = learner->backbone_unchanged();
  return r;
}

}  // namespace

TEST_CASE("lifelong: on a conflicting synthetic stream SFT forgets, ER and LifelongVLA retain", "[lifelong]") {
  Rng rng(5);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 40);
  const int steps = 120;
  const StreamResult sft = run_stream("sft", tasks, steps);
  const StreamResult er = run_stream("er", tasks, steps);
  const StreamResult ours = run_stream("lifelong_vla", tasks, steps);
  std::printf("synthetic stream (%d tasks, %d steps each): SR / FOR  sft %.2f / %.2f  er %.2f / %.2f  "
              "lifelong_vla %.2f / %.2f; gate alpha current %.3f replay %.3f\n",
              kTasks, steps, sft.metrics.sr, sft.metrics.avg_forgetting, er.metrics.sr, er.metrics.avg_forgetting,
              ours.metrics.sr, ours.metrics.avg_forgetting, ours.alpha_current, ours.alpha_replay);
  // every method learns the task in front of it
  CHECK(sft.metrics.final_success.back() >= 0.8);
  // sequential fine-tuning forgets badly
  CHECK(sft.metrics.avg_forgetting >= 0.6);
  CHECK(sft.metrics.sr <= 0.4);
  // replay retains much more
  CHECK(er.metrics.sr >= sft.metrics.sr + 0.3);
  CHECK(ours.metrics.sr >= sft.metrics.sr + 0.3);
  CHECK(ours.metrics.avg_forgetting <= sft.metrics.avg_forgetting - 0.3);
  // (The gate's current-vs-replay split is printed, not checked: on this stream it is ~0.005
  // with the standardised context and ~0.05 with raw contexts, while on the xArm stream raw
  // contexts give every task the same alpha; see docs/lifelong.md. The gate's ability to split
  // nearly parallel contexts is checked directly in test_lora.cpp.)
  // only SFT touches the backbone
  CHECK_FALSE(sft.backbone_unchanged);
  CHECK(er.backbone_unchanged);
  CHECK(ours.backbone_unchanged);
}

TEST_CASE("lifelong: eq. 4 routing inside the learner equals separate passes per term", "[lifelong][grad]") {
  Rng rng(6);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 12);
  LearnerConfig cfg;
  cfg.batch_current = 4;
  cfg.batch_replay = 4;
  cfg.quota = 6;
  cfg.seed = 3;
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  auto l = make_learner<float>("lifelong_vla", stream_policy(), tok, cfg);
  l->begin_task(tasks[0]);
  for (int s = 0; s < 3; ++s) l->train_step();
  l->end_task();
  l->begin_task(tasks[1]);
  l->train_step();
  ParamStore<float>& st = l->policy().params();
  auto grads = [&](const char* g) { return Vec<float>(st.group(g).grad); };
  const Rng::State state = l->rng_state();
  l->compute_gradients({true, true});
  const Vec<float> sh_all = grads("lora_short"), lg_all = grads("lora_long"), gate_all = grads("gate");
  l->set_rng_state(state);
  l->compute_gradients({true, false});
  const Vec<float> sh_new = grads("lora_short"), lg_new = grads("lora_long"), gate_new = grads("gate");
  l->set_rng_state(state);
  l->compute_gradients({false, true});
  const Vec<float> sh_rep = grads("lora_short"), lg_rep = grads("lora_long"), gate_rep = grads("gate");
  REQUIRE(sh_all.norm() > 0);
  REQUIRE(lg_all.norm() > 0);
  // short-term: current-sample gradients only; long-term: replay (+ distillation) only
  CHECK((sh_all - sh_new).norm() <= 1e-5 * sh_all.norm());
  CHECK(sh_rep.norm() == 0.0f);
  CHECK((lg_all - lg_rep).norm() <= 1e-5 * lg_all.norm());
  CHECK(lg_new.norm() == 0.0f);
  // the gate sees both
  CHECK((gate_all - gate_new - gate_rep).norm() <= 1e-4 * gate_all.norm());
  CHECK(gate_new.norm() > 0);
  CHECK(gate_rep.norm() > 0);
  l->end_task();
}

TEST_CASE("lifelong: every method runs through the one interface", "[lifelong]") {
  Rng rng(7);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 8);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg = small_batches(4);
  cfg.ewc_batches = 2;
  for (const std::string& m : method_names()) {
    INFO("method " << m);
    auto l = make_learner<float>(m, stream_policy(), tok, cfg);
    for (int t = 0; t < 3; ++t) {
      l->begin_task(tasks[static_cast<std::size_t>(t)]);
      for (int s = 0; s < 3; ++s) {
        const StepLosses losses = l->train_step();
        CHECK(std::isfinite(losses.total));
      }
      l->end_task();
    }
    const Mat<float> a = l->predict(tasks[0].samples[0].images.data(), "do the task", tasks[0].samples[0].state);
    CHECK(a.rows() == 2);
    CHECK(a.allFinite());
    CHECK(l->trainable_parameters() > 0);
    const MethodSpec spec = method_spec(m);
    const auto bytes = l->replay_bytes_by_task();
    if (spec.replay == ReplayKind::None) CHECK(bytes.empty());
    else CHECK(bytes.size() == 3);
    if (!spec.train_backbone) CHECK(l->backbone_unchanged());
  }
}

TEST_CASE("lifelong: Joint with the whole decoder fine-tuned keeps the prefix frozen", "[lifelong]") {
  Rng rng(9);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 8);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg = small_batches(4);
  cfg.lr_backbone = 1e-3;
  MethodSpec spec = method_spec("joint");
  spec.adapter = AdapterKind::None;
  spec.train_decoder = true;
  PolicyLearner<float> l(spec, stream_policy(), tok, cfg);
  const ParamStore<float>& st = l.policy().params();
  Index expert = 0;
  for (const ParamTensorInfo& t : st.tensors())
    if (t.name.rfind("prefix.", 0) != 0) expert += t.size();
  CHECK(l.trainable_parameters() == expert);
  CHECK(l.trainable_parameters() < st.count_all());
  const Vec<float> before = st.group("backbone").value;
  double first = 0, last = 0;
  for (int t = 0; t < 2; ++t) {
    l.begin_task(tasks[static_cast<std::size_t>(t)]);
    for (int s = 0; s < 40; ++s) {
      const double loss = l.train_step().total;
      REQUIRE(std::isfinite(loss));
      if (t == 0 && s < 5) first += loss / 5;
      if (t == 1 && s >= 35) last += loss / 5;
    }
    l.end_task();
  }
  CHECK(last < first);
  CHECK_FALSE(l.backbone_unchanged());
  const Vec<float>& after = st.group("backbone").value;
  for (const ParamTensorInfo& t : st.tensors()) {
    if (t.group != st.group_id("backbone")) continue;
    INFO(t.name);
    const bool same = after.segment(t.offset, t.size()) == before.segment(t.offset, t.size());
    if (t.name.rfind("prefix.", 0) == 0) CHECK(same);
  }
  CHECK(after != before);
}

TEST_CASE("lifelong: LifelongVLA standardises the gate context on the first task; per-task alphas", "[lifelong]") {
  Rng rng(11);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 6);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg = small_batches(3);
  {
    const bool norm = true;  // always, since the raw context was retired (docs/experiments/gate-variants.md)
    PolicyLearner<float> l(method_spec("lifelong_vla"), stream_policy(), tok, cfg);
    REQUIRE(l.policy().gate() != nullptr);
    l.begin_task(tasks[0]);
    REQUIRE(l.policy().gate()->context_normalized() == norm);
    if (norm) {
      // center = mean of the first task's frozen contexts (slow recomputation)
      Vec<float> mean = Vec<float>::Zero(stream_policy().width);
      PolicyWorkspace<float> ws;
      for (const LifelongSample<float>& s : tasks[0].samples) {
        Mat<float> h;
        std::vector<unsigned char> valid;
        Vec<float> ctx;
        l.policy().make_prefix_cache(s.images.data(), l.policy().encode_text(s.instruction), h, valid, ctx, ws);
        mean += ctx / static_cast<float>(tasks[0].samples.size());
      }
      CHECK((l.policy().gate()->context_center() - mean).norm() < 1e-4f * (1.0f + mean.norm()));
      CHECK(l.policy().gate()->context_spread() > 0.0f);
    }
    l.train_step();
    l.end_task();
    const Vec<float> center = norm ? l.policy().gate()->context_center() : Vec<float>();
    l.begin_task(tasks[1]);  // later tasks keep the first task's statistics
    if (norm) CHECK(l.policy().gate()->context_center() == center);
    l.train_step();
    l.end_task();
    // the gate's view of each remembered task, from the cached contexts
    const auto by_task = l.gate_alpha_by_task();
    REQUIRE(by_task.size() == 2);
    for (const auto& kv : by_task) CHECK((kv.second > 0.0 && kv.second < 1.0));
    // a restored learner has the same standardisation
    const std::string dir = (std::filesystem::temp_directory_path() / "lvla_gate_ctx_state").string();
    l.save_state(dir);
    PolicyLearner<float> r(method_spec("lifelong_vla"), stream_policy(), tok, cfg);
    r.load_state(dir);
    CHECK(r.policy().gate()->context_normalized() == norm);
    if (norm) CHECK(r.policy().gate()->context_center() == center);
    CHECK(r.gate_alpha_by_task() == by_task);
    std::filesystem::remove_all(dir);
  }
  // methods without a gate or without a prefix cache report nothing
  PolicyLearner<float> er(method_spec("er"), stream_policy(), tok, cfg);
  er.begin_task(tasks[0]);
  er.end_task();
  CHECK(er.gate_alpha_by_task().empty());
}

TEST_CASE("lifelong: the long-term pathway's first update at task 2 is a fresh optimizer's", "[lifelong][optim]") {
  // Task 1 has no replay rows, so eq. 4 gives the long-term pathway no gradient: its weights,
  // moments and AdamW step stay untouched, and at task 2 its first update has the bias
  // correction of step 1 (each element moves by the group's rate times g / (|g| + eps), plus
  // weight decay), not of step 1 + the task-1 steps.
  Rng rng(13);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 6);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg = small_batches(3);
  cfg.warmup_steps = 0;  // rates large against the weights' float rounding
  cfg.lr_short = 3e-3;
  cfg.lr_long = 1e-3;
  PolicyLearner<float> l(method_spec("lifelong_vla"), stream_policy(), tok, cfg);
  auto& store = l.policy().params();
  const std::size_t lg = static_cast<std::size_t>(
      std::find_if(store.groups().begin(), store.groups().end(),
                   [](const auto& g) { return g.name == AdapterGroups::long_term; }) -
      store.groups().begin());
  REQUIRE(lg < store.groups().size());
  const Vec<float> initial = store.groups()[lg].value;
  l.begin_task(tasks[0]);
  const int task1_steps = 12;
  for (int s = 0; s < task1_steps; ++s) l.train_step();
  l.end_task();
  CHECK(l.optimizer().group_states()[lg].step == 0);
  CHECK(store.groups()[lg].value == initial);
  l.begin_task(tasks[1]);
  l.train_step();
  CHECK(l.optimizer().group_states()[lg].step == 1);
  const auto& g = store.groups()[lg];
  REQUIRE(g.grad.cwiseAbs().maxCoeff() > 0.0f);
  const double lr = g.options.lr * l.lr_factor(1), wd = g.options.weight_decay;
  double worst = 0.0, moved = 0.0;
  for (Index i = 0; i < g.size(); ++i) {
    const double gi = g.grad[i];
    const double expected = initial[i] * (1.0 - lr * wd) - lr * gi / (std::abs(gi) + 1e-8);
    worst = std::max(worst, std::abs(static_cast<double>(g.value[i]) - expected));
    moved = std::max(moved, static_cast<double>(std::abs(g.value[i] - initial[i])));
  }
  // the step counted from task 1 would have moved elements by 0.1 / (1 - 0.9^13) *
  // sqrt(1 - 0.999^13) / sqrt(0.001) = 0.55 times the rate instead of 1
  CHECK(moved > 0.9 * lr);
  CHECK(worst < 0.02 * lr + 1e-6 * initial.cwiseAbs().maxCoeff());
}

TEST_CASE("lifelong: the tied-gate ablation puts the pathways in fixed roles and leaves the gate untrained",
          "[lifelong][grad]") {
  // lifelong_vla_tied_gate: alpha 0 on current rows (short-term pathway only), 1 on replay rows
  // (long-term only); no gradient reaches the gate; the teacher gives the task it learned last
  // alpha 0, so at the first step of task 2 (student = teacher) the distillation is not 0, as it
  // would be with the student's alphas.
  Rng rng(17);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 8);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  PolicyLearner<float> l(method_spec("lifelong_vla_tied_gate"), stream_policy(), tok, small_batches(4));
  ParamStore<float>& st = l.policy().params();
  auto grads = [&](const char* g) { return Vec<float>(st.group(g).grad); };
  const Vec<float> gate_before = st.group(AdapterGroups::gate).value;
  l.begin_task(tasks[0]);
  for (int s = 0; s < 3; ++s) l.train_step();
  CHECK(grads(AdapterGroups::long_term).norm() == 0.0f);
  CHECK(grads(AdapterGroups::gate).norm() == 0.0f);
  for (const auto& a : l.last_step_alphas()) CHECK(a.first == 0.0);
  l.end_task();
  l.begin_task(tasks[1]);
  const Rng::State state = l.rng_state();
  const StepLosses first = l.compute_gradients({true, true});
  CHECK(first.distill > 0.0);
  CHECK(grads(AdapterGroups::gate).norm() == 0.0f);
  const std::vector<std::pair<double, bool>> alphas = l.last_step_alphas();
  REQUIRE(alphas.size() == 8);
  for (const auto& a : alphas) CHECK(a.first == (a.second ? 1.0 : 0.0));
  l.set_rng_state(state);
  l.compute_gradients({true, false});
  CHECK(grads(AdapterGroups::short_term).norm() > 0.0f);
  CHECK(grads(AdapterGroups::long_term).norm() == 0.0f);
  l.set_rng_state(state);
  l.compute_gradients({false, true});
  CHECK(grads(AdapterGroups::short_term).norm() == 0.0f);
  CHECK(grads(AdapterGroups::long_term).norm() > 0.0f);
  for (int s = 0; s < 3; ++s) l.train_step();
  l.end_task();
  CHECK(st.group(AdapterGroups::gate).value == gate_before);
  // with adapters on the prefix encoder the tied alphas stay with their batch: caching a
  // finished task's prefixes one sample at a time works
  PolicyConfig adapted = stream_policy();
  adapted.adapt_prefix = true;
  PolicyLearner<float> a(method_spec("lifelong_vla_tied_gate"), adapted, tok, small_batches(4));
  for (int t = 0; t < 2; ++t) {
    a.begin_task(tasks[static_cast<std::size_t>(t)]);
    a.train_step();
    CHECK_NOTHROW(a.end_task());
  }
}

TEST_CASE("lifelong: image augmentation changes the training images, deterministically, for every method",
          "[lifelong][augment]") {
  Rng rng(19);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 8);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig plain = small_batches(4);
  LearnerConfig aug = plain;
  aug.augment = ImageAugmentation::standard(stream_policy().image_size);
  REQUIRE(aug.augment.enabled());
  for (const char* method : {"lifelong_vla", "er", "sft"}) {
    INFO(method);
    auto losses = [&](const LearnerConfig& cfg) { return stream_losses(method, cfg, tok, tasks, 2, 2); };
    const std::vector<double> a = losses(aug), b = losses(aug), p = losses(plain);
    CHECK(a == b);          // seeded
    CHECK(a[0] != p[0]);    // the first step already sees other images
  }
  LearnerConfig wide = plain;
  wide.augment.max_shift = static_cast<int>(stream_policy().image_size);
  CHECK_THROWS_WITH(PolicyLearner<float>(method_spec("er"), stream_policy(), tok, wide),
                    Catch::Contains("max_shift must be in [0, "));
}

TEST_CASE("lifelong: raw and prefix-cache replay train the same bits unless images are augmented",
          "[lifelong][augment]") {
  // With a frozen prefix encoder the cache holds what encoding the raw images would give, so the
  // two replay kinds (lifelong_vla, lifelong_vla_raw_replay) are one method; augmentation is what
  // separates them: raw replay re-augments what it draws, the cache cannot.
  Rng rng(23);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 8);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  const LearnerConfig plain = small_batches(6);
  LearnerConfig aug = plain;
  aug.augment = ImageAugmentation::standard(stream_policy().image_size);
  auto losses = [&](const char* method, const LearnerConfig& cfg) { return stream_losses(method, cfg, tok, tasks, 3, 2); };
  const std::vector<double> prefix = losses("lifelong_vla", plain), raw = losses("lifelong_vla_raw_replay", plain);
  REQUIRE(prefix.size() == 6);
  CHECK(prefix == raw);
  const std::vector<double> prefix_aug = losses("lifelong_vla", aug), raw_aug = losses("lifelong_vla_raw_replay", aug);
  CHECK(prefix_aug[0] == raw_aug[0]);  // task 1: no replay yet, the same augmented current rows
  CHECK(prefix_aug[1] == raw_aug[1]);
  CHECK(prefix_aug[2] != raw_aug[2]);  // task 2: the replay rows differ (re-augmented or cached)
}

TEST_CASE("lifelong: with adapters on the prefix, raw replay with its kept gate contexts resumes bit-identically",
          "[lifelong]") {
  // The learner computes each raw sample's gate context once (the current task's in begin_task,
  // the replay entries' when they enter the memory, again after load_state, since replay files
  // hold none); a context that differed from the frozen pass's would part the two streams.
  Rng rng(29);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 8);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  PolicyConfig adapted = stream_policy();
  adapted.adapt_prefix = true;
  const LearnerConfig cfg = small_batches(6);
  for (const char* method : {"lifelong_vla_raw_replay", "lifelong_vla_tied_gate"}) {
    INFO(method);
    PolicyLearner<float> a(method_spec(method), adapted, tok, cfg), b(method_spec(method), adapted, tok, cfg);
    std::vector<double> la, lb;
    for (int t = 0; t < 3; ++t) {
      a.begin_task(tasks[static_cast<std::size_t>(t)]);
      for (int s = 0; s < 2; ++s) la.push_back(a.train_step().total);
      a.end_task();
    }
    for (int t = 0; t < 2; ++t) {
      b.begin_task(tasks[static_cast<std::size_t>(t)]);
      for (int s = 0; s < 2; ++s) lb.push_back(b.train_step().total);
      b.end_task();
    }
    const std::string dir = (std::filesystem::temp_directory_path() / "lvla_adapted_raw_state").string();
    b.save_state(dir);
    PolicyLearner<float> r(method_spec(method), adapted, tok, cfg);
    r.load_state(dir);
    std::filesystem::remove_all(dir);
    r.begin_task(tasks[2]);
    for (int s = 0; s < 2; ++s) lb.push_back(r.train_step().total);
    r.end_task();
    CHECK(lb == la);
    CHECK(la[4] != la[2]);  // task 3 trains on other data
    for (std::size_t g = 0; g < a.policy().params().groups().size(); ++g)
      CHECK(a.policy().params().groups()[g].value == r.policy().params().groups()[g].value);
  }
}

TEST_CASE("lifelong: the weight average (ema_decay) against a slow reference; end_task commits it", "[lifelong]") {
  Rng rng(21);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 6);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg = small_batches(3);
  LearnerConfig avg_cfg = cfg;
  avg_cfg.ema_decay = 0.8;
  // the average does not change training within a task: a learner without it trains the same
  // weights, from which the reference average is accumulated in double
  PolicyLearner<float> a(method_spec("lifelong_vla"), stream_policy(), tok, avg_cfg);
  PolicyLearner<float> b(method_spec("lifelong_vla"), stream_policy(), tok, cfg);
  a.begin_task(tasks[0]);
  b.begin_task(tasks[0]);
  const auto& groups = b.policy().params().groups();
  std::vector<Eigen::VectorXd> ref;
  for (const auto& g : groups) ref.push_back(g.value.cast<double>());
  for (int s = 0; s < 6; ++s) {
    a.train_step();
    b.train_step();
    for (std::size_t g = 0; g < groups.size(); ++g) ref[g] = 0.8 * ref[g] + 0.2 * groups[g].value.cast<double>();
  }
  auto max_diff = [&](PolicyLearner<float>& l, bool against_ref) {
    double d = 0;
    int trained = 0;
    for (std::size_t g = 0; g < groups.size(); ++g) {
      const Eigen::VectorXd x = l.policy().params().groups()[g].value.cast<double>();
      const Eigen::VectorXd y = against_ref ? ref[g] : groups[g].value.cast<double>();
      if (!groups[g].options.frozen && (y - groups[g].value.cast<double>()).norm() > 0) ++trained;
      d = std::max(d, (x - y).cwiseAbs().maxCoeff());
    }
    if (against_ref) CHECK(trained > 0);  // the average differs from the trained weights somewhere
    return d;
  };
  CHECK(max_diff(a, false) == 0.0);  // the trained weights are in place
  a.swap_averaged_weights();
  CHECK(a.averaged_weights_swapped());
  CHECK(max_diff(a, true) < 1e-6);
  REQUIRE_THROWS_WITH(a.train_step(), Catch::Contains("swap_averaged_weights"));
  a.swap_averaged_weights();
  CHECK(max_diff(a, false) == 0.0);  // swapped back bit-exactly
  CHECK(a.backbone_unchanged());
  a.end_task();
  CHECK(max_diff(a, true) < 1e-6);  // end_task put the average in place
  CHECK(!a.averaged_weights_swapped());
  REQUIRE_THROWS_WITH(a.swap_averaged_weights(), Catch::Contains("only during a task"));
  // the teacher is a snapshot of the average: on the next task's first step student and teacher
  // agree, so the distillation loss is zero (it would not be with the trained weights' snapshot)
  const std::string dir = (std::filesystem::temp_directory_path() / "lvla_ema_state").string();
  a.save_state(dir);
  PolicyLearner<float> r(method_spec("lifelong_vla"), stream_policy(), tok, avg_cfg);
  r.load_state(dir);
  std::filesystem::remove_all(dir);
  a.begin_task(tasks[1]);
  r.begin_task(tasks[1]);
  const StepLosses first = a.train_step();
  CHECK(first.replay > 0.0);
  CHECK(first.distill == Approx(0.0).margin(1e-12));
  r.train_step();
  for (int s = 0; s < 2; ++s) {
    a.train_step();
    r.train_step();
  }
  a.end_task();
  r.end_task();
  // a resumed learner continues with the same weights and the same average
  for (std::size_t g = 0; g < groups.size(); ++g)
    CHECK(a.policy().params().groups()[g].value == r.policy().params().groups()[g].value);
  // with the average off there is nothing to swap; the decay must lie in [0, 1)
  b.end_task();
  b.begin_task(tasks[1]);
  REQUIRE_THROWS_WITH(b.swap_averaged_weights(), Catch::Contains("ema_decay = 0"));
  for (double bad : {1.0, -0.1, std::nan("")}) {
    LearnerConfig c = cfg;
    c.ema_decay = bad;
    REQUIRE_THROWS_WITH(make_learner<float>("er", stream_policy(), tok, c), Catch::Contains("ema_decay"));
  }
}

TEST_CASE("lifelong: Joint's sampling over the seen tasks against a slow reference", "[lifelong]") {
  // three tasks of 1, 3 and 6 samples
  std::vector<TaskData<float>> data(3);
  const std::size_t sizes[3] = {1, 3, 6};
  for (std::size_t t = 0; t < 3; ++t) {
    data[t].name = "t" + std::to_string(t);
    data[t].samples.resize(sizes[t]);
  }
  const std::vector<const TaskData<float>*> tasks = {&data[0], &data[1], &data[2]};
  // the draws are the reference's: a task, then a sample of it
  Rng rng(5), ref(5);
  for (int i = 0; i < 200; ++i) {
    const auto d = draw_joint_sample(tasks, rng);
    const std::size_t t = static_cast<std::size_t>(ref.uniform_int(3));
    CHECK(d.first == t);
    CHECK(d.second == static_cast<std::size_t>(ref.uniform_int(sizes[t])));
  }
  // frequencies: each task 1/3, whatever its size
  const int n = 30000;
  std::vector<int> per_task(3, 0);
  for (int i = 0; i < n; ++i) ++per_task[draw_joint_sample(tasks, rng).first];
  for (int c : per_task) CHECK(std::abs(c / double(n) - 1.0 / 3) < 0.015);
  // bad input
  CHECK_THROWS_WITH(draw_joint_sample(std::vector<const TaskData<float>*>{}, rng), Catch::Contains("no tasks"));
  TaskData<float> empty;
  empty.name = "empty";
  CHECK_THROWS_WITH(draw_joint_sample(std::vector<const TaskData<float>*>{&empty, &empty}, rng),
                    Catch::Contains("'empty' has no samples"));
}
TEST_CASE("lifelong: the weight average's decay warm-up (ema_warmup) against a slow reference", "[lifelong]") {
  Rng rng(22);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 6);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg = small_batches(3);
  LearnerConfig wcfg = cfg;
  wcfg.ema_decay = 0.9;
  wcfg.ema_warmup = true;
  PolicyLearner<float> a(method_spec("er"), stream_policy(), tok, wcfg);
  PolicyLearner<float> b(method_spec("er"), stream_policy(), tok, cfg);
  CHECK(a.ema_decay_at(1) == Approx(2.0 / 11));
  CHECK(a.ema_decay_at(79) == Approx(80.0 / 89));  // (1 + n) / (10 + n) reaches 0.9 at n = 80
  CHECK(a.ema_decay_at(79) < 0.899);
  CHECK(a.ema_decay_at(81) == Approx(0.9));
  CHECK(a.ema_decay_at(5000) == Approx(0.9));
  CHECK(b.ema_decay_at(1) == 0.0);  // off: the configured decay, here 0
  a.begin_task(tasks[0]);
  b.begin_task(tasks[0]);
  const auto& groups = b.policy().params().groups();
  std::vector<Eigen::VectorXd> ref, plain;
  for (const auto& g : groups) ref.push_back(g.value.cast<double>());
  plain = ref;
  for (int n = 1; n <= 8; ++n) {
    a.train_step();
    b.train_step();
    const double d = std::min(0.9, (1.0 + n) / (10.0 + n));
    for (std::size_t g = 0; g < groups.size(); ++g) {
      ref[g] = d * ref[g] + (1 - d) * groups[g].value.cast<double>();
      plain[g] = 0.9 * plain[g] + 0.1 * groups[g].value.cast<double>();
    }
  }
  a.end_task();  // puts the average in place
  double err = 0, gap = 0;
  for (std::size_t g = 0; g < groups.size(); ++g) {
    const Eigen::VectorXd x = a.policy().params().groups()[g].value.cast<double>();
    err = std::max(err, (x - ref[g]).cwiseAbs().maxCoeff());
    gap = std::max(gap, (x - plain[g]).cwiseAbs().maxCoeff());
  }
  CHECK(err < 1e-6);
  CHECK(gap > 100 * 1e-6);  // the warm-up changed the average (it is not the constant decay's)
  LearnerConfig bad = cfg;
  bad.ema_warmup = true;  // without an average
  REQUIRE_THROWS_WITH(make_learner<float>("er", stream_policy(), tok, bad), Catch::Contains("ema_warmup"));
}

TEST_CASE("lifelong: the per-task learning-rate decay (lr_decay_steps) follows the cosine; the step scales with it", "[lifelong]") {
  Rng rng(23);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 6);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg = small_batches(3);
  // off (the default): linear warm-up over warmup_steps, then constant
  PolicyLearner<float> plain(method_spec("er"), stream_policy(), tok, cfg);
  CHECK(plain.lr_factor(1) == Approx(1.0 / 20));
  CHECK(plain.lr_factor(20) == 1.0);
  CHECK(plain.lr_factor(5000) == 1.0);
  // on: warm-up over 2 steps, cosine from 1 at step 2 to the floor 0.25 at step 6, floor after
  LearnerConfig dc = cfg;
  dc.warmup_steps = 2;
  dc.lr_decay_steps = 6;
  dc.lr_floor = 0.25;
  PolicyLearner<float> decayed(method_spec("er"), stream_policy(), tok, dc);
  const double pi = 3.14159265358979323846;
  const double expected[] = {0.5, 1.0, 0.25 + 0.75 * 0.5 * (1 + std::cos(pi / 4)), 0.625,
                             0.25 + 0.75 * 0.5 * (1 + std::cos(3 * pi / 4)), 0.25, 0.25, 0.25};
  for (int s = 1; s <= 8; ++s) CHECK(decayed.lr_factor(s) == Approx(expected[s - 1]).epsilon(1e-12));
  REQUIRE_THROWS_WITH(decayed.lr_factor(0), Catch::Contains("count from 1"));
  // the optimizer step uses it: without warm-up, the first update of a decayed learner is the
  // plain learner's times the factor (same weights, batch and gradients at step 1; AdamW's step
  // and its weight decay are linear in the rate)
  LearnerConfig c0 = cfg, c1 = cfg;
  c0.warmup_steps = 0;
  c1.warmup_steps = 0;
  c1.lr_decay_steps = 3;
  c1.lr_floor = 0.1;
  PolicyLearner<float> a(method_spec("er"), stream_policy(), tok, c0);
  PolicyLearner<float> b(method_spec("er"), stream_policy(), tok, c1);
  const double f = b.lr_factor(1);
  CHECK(f == Approx(0.1 + 0.9 * 0.5 * (1 + std::cos(pi / 3))).epsilon(1e-12));
  std::vector<Eigen::VectorXd> start;
  for (const auto& g : a.policy().params().groups()) start.push_back(g.value.cast<double>());
  a.begin_task(tasks[0]);
  b.begin_task(tasks[0]);
  const StepLosses la = a.train_step(), lb = b.train_step();
  CHECK(la.total == lb.total);
  check_update_ratio(a, b, start, f);
  // the next task starts the schedule again: two learners restored from b's state after task 0
  // (same weights and optimizer moments), one decayed and one not, take task 1's first update
  // in the same ratio f (it would be the floor 0.1 if the step count ran on across tasks)
  b.end_task();
  const std::string dir = (std::filesystem::temp_directory_path() / "lvla_lr_decay_state").string();
  b.save_state(dir);
  PolicyLearner<float> b1(method_spec("er"), stream_policy(), tok, c1), b0(method_spec("er"), stream_policy(), tok, c0);
  b1.load_state(dir);
  b0.load_state(dir);
  std::filesystem::remove_all(dir);
  std::vector<Eigen::VectorXd> mid;
  for (const auto& g : b1.policy().params().groups()) mid.push_back(g.value.cast<double>());
  b1.begin_task(tasks[1]);
  b0.begin_task(tasks[1]);
  b1.train_step();
  b0.train_step();
  check_update_ratio(b0, b1, mid, f);
  // bad settings
  for (auto bad : {std::pair<int, double>{-1, 0.1}, {10, 0.1}, {20, 0.1}, {100, -0.5}, {100, 1.5}}) {
    LearnerConfig c = cfg;  // warm-up 20: a decay over 10 or 20 steps has nothing left to decay
    c.lr_decay_steps = bad.first;
    c.lr_floor = bad.second;
    REQUIRE_THROWS_WITH(make_learner<float>("er", stream_policy(), tok, c),
                        Catch::Contains(bad.second >= 0 && bad.second <= 1 ? "lr_decay_steps" : "lr_floor"));
  }
}

TEST_CASE("lifelong: prefix-cache replay stores far fewer bytes than raw replay", "[lifelong]") {
  Rng rng(8);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 8);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg;
  cfg.quota = 5;
  auto prefix = make_learner<float>("lifelong_vla", stream_policy(), tok, cfg);
  auto raw = make_learner<float>("lifelong_vla_raw_replay", stream_policy(), tok, cfg);
  for (auto* l : {prefix.get(), raw.get()}) {
    l->begin_task(tasks[0]);
    l->train_step();
    l->end_task();
  }
  const std::size_t pb = prefix->replay_bytes_by_task().at(0), rb = raw->replay_bytes_by_task().at(0);
  const PolicyConfig pc = stream_policy();
  // prefix entry: (T_pre x C) floats + mask + state + actions + context
  const std::size_t per_prefix = static_cast<std::size_t>(pc.prefix_tokens() * pc.width * 4 + pc.prefix_tokens() +
                                                          4 * (pc.state_dim + pc.horizon * pc.action_dim + pc.width));
  CHECK(pb == 5 * per_prefix);
  // raw entry: image bytes + token ids + state + actions
  const std::size_t per_raw = static_cast<std::size_t>(8 * 8 * 3 + 4 * pc.max_text_tokens + 4 * (pc.state_dim + pc.horizon * pc.action_dim));
  CHECK(rb == 5 * per_raw);
}

TEST_CASE("lifelong: invalid configs and data throw lvla::Error", "[lifelong][bad-input]") {
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg;
  auto bad = [&](auto mutate) {
    LearnerConfig c = cfg;
    mutate(c);
    return c;
  };
  REQUIRE_THROWS_AS(make_learner<float>("lifelong_vla", stream_policy(), tok, bad([](LearnerConfig& c) { c.memory = 0; })), Error);
  REQUIRE_THROWS_AS(make_learner<float>("lifelong_vla", stream_policy(), tok, bad([](LearnerConfig& c) { c.quota = 0; })), Error);
  REQUIRE_THROWS_AS(make_learner<float>("lifelong_vla", stream_policy(), tok, bad([](LearnerConfig& c) { c.lambda = -1; })), Error);
  REQUIRE_THROWS_AS(make_learner<float>("lifelong_vla", stream_policy(), tok, bad([](LearnerConfig& c) { c.beta = -0.1; })), Error);
  REQUIRE_THROWS_AS(make_learner<float>("lifelong_vla", stream_policy(), tok, bad([](LearnerConfig& c) { c.lr_short = -1; })), Error);
  REQUIRE_THROWS_AS(make_learner<float>("lifelong_vla", stream_policy(), tok, bad([](LearnerConfig& c) { c.lr_long = 1.0; })), Error);
  REQUIRE_THROWS_AS(make_learner<float>("no_such_method", stream_policy(), tok, cfg), Error);
  auto l = make_learner<float>("er", stream_policy(), tok, cfg);
  TaskData<float> empty;
  empty.name = "empty";
  REQUIRE_THROWS_AS(l->begin_task(empty), Error);
  REQUIRE_THROWS_AS(l->train_step(), Error);
  REQUIRE_THROWS_AS(l->end_task(), Error);
  Rng rng(1);
  std::vector<TaskData<float>> tasks = make_stream(rng, 2);
  tasks[0].samples[0].actions = Mat<float>(3, 2);
  REQUIRE_THROWS_AS(l->begin_task(tasks[0]), Error);
  // atomic_vla opens an expert per task: a stream longer than max_experts says what to raise
  PolicyConfig two = stream_policy();
  two.adapter.max_experts = 2;
  cfg.batch_current = cfg.batch_replay = cfg.quota = 2;
  auto atomic = make_learner<float>("atomic_vla", two, tok, cfg);
  const std::vector<TaskData<float>> three = make_stream(rng, 2);
  REQUIRE(three.size() >= 3);
  for (int t = 0; t < 2; ++t) {
    atomic->begin_task(three[static_cast<std::size_t>(t)]);
    atomic->train_step();
    atomic->end_task();
  }
  REQUIRE_THROWS_WITH(atomic->begin_task(three[2]), Catch::Contains("max_experts"));
  CHECK(atomic->tasks_done() == 2);
}

TEST_CASE("lifelong: a later task's non-finite data and a non-finite gradient stop with an error", "[lifelong][bad-input]") {
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  Rng rng(3);
  std::vector<TaskData<float>> tasks = make_stream(rng, 3);
  PolicyLearner<float> l(method_spec("er"), stream_policy(), tok, small_batches(3));
  l.begin_task(tasks[0]);
  l.train_step();
  l.end_task();
  // only the first task's data went through the normaliser's fit; the others are checked too
  tasks[1].samples[2].actions(1, 0) = std::nanf("");
  REQUIRE_THROWS_WITH(l.begin_task(tasks[1]), Catch::Contains("non-finite action"));
  tasks[1].samples[2].actions(1, 0) = 0.f;
  tasks[1].samples[2].state[0] = std::numeric_limits<float>::infinity();
  REQUIRE_THROWS_WITH(l.begin_task(tasks[1]), Catch::Contains("non-finite state"));
  tasks[1].samples[2].state[0] = 0.f;
  l.begin_task(tasks[1]);
  // a NaN weight makes every gradient NaN: the step is refused before any weight moves
  auto& lora = l.policy().params().group("lora");
  lora.value[0] = std::nanf("");
  const Vec<float> before = lora.value;
  const std::int64_t steps = l.optimizer().steps();
  REQUIRE_THROWS_WITH(l.train_step(), Catch::Contains("not finite") && Catch::Contains("step 1 of task 2"));
  CHECK(l.optimizer().steps() == steps);
  CHECK(lora.value.tail(lora.value.size() - 1) == before.tail(before.size() - 1));
}

namespace {

// The synthetic stream with an auxiliary target per sample that only the image tells: every
// sample's image brightened or darkened by its own amount, which is the target, and a constant
// entry.
std::vector<TaskData<float>> with_aux_targets(std::vector<TaskData<float>> tasks, Rng& rng) {
  for (TaskData<float>& t : tasks)
    for (LifelongSample<float>& s : t.samples) {
      const double shift = rng.uniform(-40.0, 40.0);
      for (std::uint8_t& v : s.images) v = static_cast<std::uint8_t>(std::clamp(v + shift, 0.0, 255.0));
      s.aux = Vec<float>(2);
      s.aux << static_cast<float>(shift), 0.5f;
    }
  return tasks;
}

}  // namespace

TEST_CASE("lifelong: the auxiliary loss (aux_weight) against finite differences; it trains, resumes and is validated",
          "[lifelong][grad]") {
  Rng rng(31);
  const std::vector<TaskData<float>> tasks = with_aux_targets(make_stream(rng, 12), rng);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg = small_batches(3);
  cfg.aux_weight = 0.5;
  cfg.seed = 5;
  PolicyLearner<float> l(method_spec("er"), stream_policy(), tok, cfg);
  CHECK(l.aux_head() == nullptr);
  l.begin_task(tasks[0]);
  REQUIRE(l.aux_head() != nullptr);
  CHECK(l.aux_head()->group("aux_head").size() == 2 * (32 + 1));
  // it trains: the head (zero at the start) and the adapters bring the error down
  double first = 0, last = 0;
  for (int s = 0; s < 150; ++s) {
    const StepLosses L = l.train_step();
    REQUIRE(L.aux >= 0);
    CHECK(L.total == Approx(L.new_task + 0.5 * L.aux).epsilon(1e-12));
    if (s < 10) first += L.aux / 10;
    if (s >= 140) last += L.aux / 10;
  }
  CHECK(first > 0.3);  // standardised targets: about 1 for the zero head's first entry, 0 for the constant
  CHECK(last < 0.5 * first);
  // the gradients of the whole objective, on the adapters and on the head, against central
  // differences of the loss on the same batch and diffusion draws (in double: the float loss)
  const Rng::State state = l.rng_state();
  l.compute_gradients();
  const Vec<float> grads[2] = {l.policy().params().group("lora").grad, l.aux_head()->group("aux_head").grad};
  for (int which = 0; which < 2; ++which) {
    auto& g = which == 0 ? l.policy().params().group("lora") : l.aux_head()->group("aux_head");
    const Vec<float>& grad = grads[which];
    REQUIRE(grad.norm() > 0);
    std::vector<Index> idx(static_cast<std::size_t>(grad.size()));
    std::iota(idx.begin(), idx.end(), Index(0));
    std::partial_sort(idx.begin(), idx.begin() + 4, idx.end(),
                      [&](Index a, Index b) { return std::abs(grad[a]) > std::abs(grad[b]); });
    for (int k = 0; k < 4; ++k) {
      const Index i = idx[static_cast<std::size_t>(k)];
      const float h = 1e-2f, v0 = g.value[i];
      g.value[i] = v0 + h;
      l.set_rng_state(state);
      const double up = l.compute_gradients().total;
      g.value[i] = v0 - h;
      l.set_rng_state(state);
      const double down = l.compute_gradients().total;
      g.value[i] = v0;
      const double fd = (up - down) / (2.0 * h);
      CHECK(fd == Approx(grad[i]).epsilon(0.05).margin(1e-4));
    }
  }
  l.set_rng_state(state);
  l.end_task();
  // a resumed learner continues bit-identically, head and its optimizer included
  const std::string dir = (std::filesystem::temp_directory_path() / "lvla_aux_state").string();
  l.save_state(dir);
  PolicyLearner<float> r(method_spec("er"), stream_policy(), tok, cfg);
  r.load_state(dir);
  l.begin_task(tasks[1]);
  r.begin_task(tasks[1]);
  for (int s = 0; s < 3; ++s) {
    const StepLosses a = l.train_step(), b = r.train_step();
    CHECK(a.total == b.total);
    CHECK(a.aux == b.aux);
  }
  CHECK(l.aux_head()->group("aux_head").value == r.aux_head()->group("aux_head").value);
  // a state with the loss refused by a learner without it, and the other way round
  LearnerConfig off = cfg;
  off.aux_weight = 0;
  PolicyLearner<float> r0(method_spec("er"), stream_policy(), tok, off);
  REQUIRE_THROWS_WITH(r0.load_state(dir), Catch::Contains("auxiliary loss"));
  // a torn file of the snapshot is refused before anything is loaded, naming the file
  {
    std::fstream f(dir + "/aux_optimizer.safetensors", std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(-1, std::ios::end);
    f.put('\x7f');
  }
  PolicyLearner<float> torn(method_spec("er"), stream_policy(), tok, cfg);
  REQUIRE_THROWS_WITH(torn.load_state(dir), Catch::Contains("aux_optimizer.safetensors") && Catch::Contains("damaged"));
  CHECK(torn.tasks_done() == 0);
  // the run record a caller adds is part of the snapshot; it may not take a learner file's name
  const std::string dir2 = dir + "_extra";
  REQUIRE_THROWS_WITH(r0.save_state(dir2, {{"policy.safetensors", "x"}}), Catch::Contains("would replace"));
  REQUIRE_THROWS_WITH(r0.save_state(dir2, {{"../run.json", "x"}}), Catch::Contains("plain file name"));
  CHECK(!std::filesystem::exists(dir2));
  r0.save_state(dir2, {{"run.json", "{\"completed_tasks\": 0}"}});
  CHECK(snapshot_valid(dir2));
  CHECK(std::filesystem::file_size(dir2 + "/run.json") == 22);
  std::filesystem::remove_all(dir2);
  std::filesystem::remove_all(dir);
  // off: no head and no loss, the targets ignored
  PolicyLearner<float> o(method_spec("er"), stream_policy(), tok, off);
  o.begin_task(tasks[0]);
  CHECK(o.train_step().aux == 0.0);
  CHECK(o.aux_head() == nullptr);
  // bad settings and data
  for (double bad : {-0.1, std::nan("")}) {
    LearnerConfig x = cfg;
    x.aux_weight = bad;
    REQUIRE_THROWS_WITH(make_learner<float>("er", stream_policy(), tok, x), Catch::Contains("aux_weight"));
  }
  std::vector<TaskData<float>> plain = make_stream(rng, 2);  // no targets
  PolicyLearner<float> p(method_spec("er"), stream_policy(), tok, cfg);
  REQUIRE_THROWS_WITH(p.begin_task(plain[0]), Catch::Contains("needs an auxiliary target"));
  std::vector<TaskData<float>> odd = with_aux_targets(make_stream(rng, 2), rng);
  odd[1].samples[1].aux = Vec<float>::Zero(3);
  PolicyLearner<float> j(method_spec("joint_offline"), stream_policy(), tok, cfg);
  j.begin_task(odd[0]);
  REQUIRE_THROWS_WITH(j.restore_seen_task(odd[1]), Catch::Contains("expected 2"));
  TaskData<float> empty;
  empty.name = "empty";
  REQUIRE_THROWS_WITH(j.restore_seen_task(empty), Catch::Contains("has no samples"));
  TaskData<float> misshapen = odd[0];  // refused by the same checks as begin_task's, before it is stored
  misshapen.samples[0].state = Vec<float>::Zero(misshapen.samples[0].state.size() + 1);
  REQUIRE_THROWS_WITH(j.restore_seen_task(misshapen), Catch::Contains("Learner::restore_seen_task: a sample of"));
  odd[1].samples[1].aux[0] = std::nanf("");
  odd[1].samples[1].aux.conservativeResize(2);
  REQUIRE_THROWS_WITH(j.restore_seen_task(odd[1]), Catch::Contains("non-finite"));
}


TEST_CASE("lifelong: the EWC state loads all or nothing and refuses stray or damaged tensors", "[lifelong][bad-input]") {
  ParamStore<float> store;
  Linear<float> lin;
  store.add_group("g", {});
  linear_register(store, "g", "lin", 3, 2, true, lin);
  store.finalize();
  store.group("g").value.setConstant(0.5f);
  OnlineEwc<float> ewc;
  ewc.absorb({{"g", Vec<float>::Ones(store.count("g"))}}, store, 0.9);
  const TensorDict good = ewc.tensors();
  REQUIRE(good.size() == 2);
  OnlineEwc<float> r;
  r.load_tensors(good, store);
  auto same = [&](const OnlineEwc<float>& e) {
    const TensorDict t = e.tensors();
    if (t.size() != good.size()) return false;
    for (std::size_t i = 0; i < t.size(); ++i)
      if (t[i].name != good[i].name || t[i].bytes != good[i].bytes) return false;
    return true;
  };
  CHECK(same(r));
  const float one = 1.0f, neg = -1.0f;
  TensorDict stray = good;
  stray.push_back(make_tensor<float>("stray", {1}, &one));
  CHECK_THROWS_WITH(r.load_tensors(stray, store), Catch::Contains("unexpected tensor 'stray'"));
  CHECK_THROWS_WITH(r.load_tensors({good[0]}, store), Catch::Contains("anchor"));
  TensorDict negative = good;
  for (NamedTensor& t : negative)
    if (t.name.rfind("fisher.", 0) == 0) std::memcpy(t.bytes.data(), &neg, 4);
  CHECK_THROWS_WITH(r.load_tensors(negative, store), Catch::Contains("negative"));
  // a state of another model: its group missing, or of another size (penalty() would index past it)
  ParamStore<float> other, larger;
  Linear<float> lin2, lin3;
  other.add_group("h", {});
  linear_register(other, "h", "lin", 3, 2, true, lin2);
  other.finalize();
  CHECK_THROWS_WITH(r.load_tensors(good, other), Catch::Contains("names no parameter group"));
  larger.add_group("g", {});
  linear_register(larger, "g", "lin", 4, 2, true, lin3);
  larger.finalize();
  CHECK_THROWS_WITH(r.load_tensors(good, larger), Catch::Contains("has 8 values, the model's group 'g' 10"));
  CHECK(same(r));  // every refused load left the state as it was
}

namespace {
// A copy of snapshot `from` at `to`, published like a real one (manifest and checksums), with
// file `name` replaced by `content`: a state whose every file is intact but one is wrong.
void restage_with(const std::string& from, const std::string& to, const std::string& name, const std::string& content) {
  std::filesystem::remove_all(to);
  SnapshotWriter w(to, "test");
  for (const auto& e : std::filesystem::directory_iterator(from)) {
    const std::string f = e.path().filename().string();
    if (f == kSnapshotManifest) continue;
    if (f == name) {
      std::ofstream(w.file(f), std::ios::binary) << content;
    } else {
      std::filesystem::copy_file(e.path(), w.file(f));
    }
  }
  w.commit();
}
std::string file_text(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}
}  // namespace

TEST_CASE("lifelong: load_state is all or nothing; generator words are strict decimals", "[lifelong][bad-input]") {
  Rng rng(5);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 4);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  const LearnerConfig cfg = small_batches(2);
  PolicyLearner<float> l(method_spec("lifelong_vla"), stream_policy(), tok, cfg);
  for (int t = 0; t < 2; ++t) {
    l.begin_task(tasks[static_cast<std::size_t>(t)]);
    l.train_step();
    l.end_task();
  }
  const std::string tmp = std::filesystem::temp_directory_path().string();
  const std::string good = tmp + "/lvla_txn_good", bad = tmp + "/lvla_txn_bad";
  l.save_state(good);
  // a teacher from another config: the policy has loaded by then and must be put back
  PolicyLearner<float> other(method_spec("er"), stream_policy(), tok, cfg);
  other.policy().save(tmp + "/lvla_txn_er.safetensors");
  restage_with(good, bad, "teacher.safetensors", file_text(tmp + "/lvla_txn_er.safetensors"));
  REQUIRE(snapshot_valid(bad));
  PolicyLearner<float> fresh(method_spec("lifelong_vla"), stream_policy(), tok, cfg);
  PolicyLearner<float> r(method_spec("lifelong_vla"), stream_policy(), tok, cfg);
  auto same_values = [](PolicyLearner<float>& a, PolicyLearner<float>& b) {
    for (std::size_t g = 0; g < a.policy().params().groups().size(); ++g)
      if (a.policy().params().groups()[g].value != b.policy().params().groups()[g].value) return false;
    return true;
  };
  REQUIRE(!same_values(l, fresh));
  REQUIRE_THROWS_WITH(r.load_state(bad), Catch::Contains("teacher.safetensors") && Catch::Contains("another config"));
  CHECK(same_values(r, fresh));  // the policy's load was undone
  CHECK(r.tasks_done() == 0);
  // a replay file that does not fit the policy: refused before any policy changes
  PolicyConfig wide = stream_policy();
  wide.image_size = 12;
  PolicyLearner<float> w(method_spec("lifelong_vla"), wide, tok, cfg);
  Rng wr(3);
  std::vector<TaskData<float>> wide_tasks = make_stream(wr, 2);
  for (TaskData<float>& td : wide_tasks)
    for (LifelongSample<float>& s : td.samples) s.images.assign(static_cast<std::size_t>(3 * 12 * 12), 100);
  w.begin_task(wide_tasks[0]);
  w.train_step();
  w.end_task();
  w.save_state(tmp + "/lvla_txn_wide");
  restage_with(good, bad, "replay.safetensors", file_text(tmp + "/lvla_txn_wide/replay.safetensors"));
  CHECK_THROWS_AS(r.load_state(bad), Error);
  CHECK(same_values(r, fresh));
  CHECK(r.tasks_done() == 0);
  // the same learner then loads the good state and continues as the original
  r.load_state(good);
  CHECK(r.tasks_done() == 2);
  CHECK(same_values(r, l));
  l.begin_task(tasks[2]);
  r.begin_task(tasks[2]);
  CHECK(l.train_step().total == r.train_step().total);
  // generator words: decimal digits only, four of them, not all zero
  const std::string json = file_text(good + "/learner.json");
  const nlohmann::json j = nlohmann::json::parse(json);
  const std::string w0 = j["rng"]["s"][0].get<std::string>();
  struct Case {
    std::string word;
    const char* error;
  };
  for (const Case& c : {Case{"-1", "decimal integer"}, Case{"12abc", "decimal integer"}, Case{"", "decimal integer"},
                        Case{" 12", "decimal integer"}, Case{"99999999999999999999", "bad generator state"}}) {
    nlohmann::json k = j;
    k["rng"]["s"][0] = c.word;
    restage_with(good, bad, "learner.json", k.dump());
    PolicyLearner<float> x(method_spec("lifelong_vla"), stream_policy(), tok, cfg);
    CHECK_THROWS_WITH(x.load_state(bad), Catch::Contains(c.error));
    CHECK(x.tasks_done() == 0);
  }
  nlohmann::json zero = j;
  for (int i = 0; i < 4; ++i) zero["rng"]["s"][static_cast<std::size_t>(i)] = "0";
  restage_with(good, bad, "learner.json", zero.dump());
  CHECK_THROWS_WITH(fresh.load_state(bad), Catch::Contains("all four words are 0"));
  nlohmann::json three = j;
  three["eval_rng"]["s"].erase(3);
  restage_with(good, bad, "learner.json", three.dump());
  CHECK_THROWS_WITH(fresh.load_state(bad), Catch::Contains("array of 4 words"));
  CHECK(w0.find_first_not_of("0123456789") == std::string::npos);
  // the task finished last (the tied-gate teacher's newest): recorded, and checked on load
  CHECK(j["last_task_id"].get<long long>() == 1);
  for (const nlohmann::json& v : {nlohmann::json("1"), nlohmann::json(-2), nlohmann::json(1.5)}) {
    nlohmann::json k = j;
    k["last_task_id"] = v;
    restage_with(good, bad, "learner.json", k.dump());
    PolicyLearner<float> x(method_spec("lifelong_vla"), stream_policy(), tok, cfg);
    CHECK_THROWS_WITH(x.load_state(bad), Catch::Contains("last_task_id that is not an integer >= -1"));
    CHECK(x.tasks_done() == 0);
  }
  for (const std::string& d : {good, bad, tmp + "/lvla_txn_wide", tmp + "/lvla_txn_er.safetensors"})
    std::filesystem::remove_all(d);
}

TEST_CASE("lifelong: a stream gives the same bits on 1 and 2 threads", "[lifelong][threads]") {
  struct Restore {
    ~Restore() {
      set_num_threads(1);
      detail::parallel_min_flops() = 5e5;
    }
  } restore;
  detail::parallel_min_flops() = 0;  // split every product of this tiny model that has two row groups
  Rng rng(12);
  const std::vector<TaskData<float>> tasks = make_stream(rng, 6);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  for (const char* method : {"lifelong_vla", "er", "sft"}) {
    std::vector<std::vector<float>> params;
    std::vector<double> losses;
    for (int threads : {1, 2}) {
      set_num_threads(threads);
      PolicyLearner<float> l(method_spec(method), stream_policy(), tok, small_batches(4));
      std::vector<float> flat;
      for (int t = 0; t < 2; ++t) {
        l.begin_task(tasks[static_cast<std::size_t>(t)]);
        for (int s = 0; s < 3; ++s) losses.push_back(l.train_step().total);
        l.end_task();
      }
      const Mat<float> a = l.predict(tasks[0].samples[0].images.data(), "do the task", tasks[0].samples[0].state);
      flat.assign(a.data(), a.data() + a.size());
      for (const auto& g : l.policy().params().groups()) flat.insert(flat.end(), g.value.data(), g.value.data() + g.value.size());
      params.push_back(flat);
    }
    INFO(method);
    CHECK(params[0] == params[1]);
    for (std::size_t i = 0; i < losses.size() / 2; ++i) CHECK(losses[i] == losses[i + losses.size() / 2]);
  }
}

namespace {

// N learners in N threads standing in for N processes: sum() adds the members' buffers in rank
// order (as the one-process micro-batches do), so any N must reproduce micro_batches = N exactly.
class ThreadGroup {
 public:
  explicit ThreadGroup(int n) : n_(n), in_(static_cast<std::size_t>(n)) {}
  int size() const { return n_; }
  template <class T>
  void sum(int rank, T* data, std::size_t len) {
    std::unique_lock<std::mutex> lk(m_);
    in_[static_cast<std::size_t>(rank)] = data;
    const long gen = gen_;
    if (++arrived_ == n_) {
      std::vector<T> acc(data_of<T>(0), data_of<T>(0) + len);
      for (int k = 1; k < n_; ++k)
        for (std::size_t i = 0; i < len; ++i) acc[i] += data_of<T>(k)[i];
      result_.assign(reinterpret_cast<const char*>(acc.data()), reinterpret_cast<const char*>(acc.data()) + len * sizeof(T));
      arrived_ = 0;
      ++gen_;
      cv_.notify_all();
    } else {
      cv_.wait(lk, [&] { return gen_ != gen; });
    }
    std::memcpy(data, result_.data(), len * sizeof(T));  // under the lock: the next sum waits for every copy
  }

 private:
  template <class T>
  const T* data_of(int k) const { return static_cast<const T*>(in_[static_cast<std::size_t>(k)]); }
  int n_, arrived_ = 0;
  long gen_ = 0;
  std::vector<const void*> in_;
  std::vector<char> result_;
  std::mutex m_;
  std::condition_variable cv_;
};

class ThreadCommunicator final : public Communicator {
 public:
  ThreadCommunicator(ThreadGroup& g, int rank) : g_(g), rank_(rank) {}
  int rank() const override { return rank_; }
  int size() const override { return g_.size(); }
  void sum(float* d, std::size_t n) override { g_.sum(rank_, d, n); }
  void sum(double* d, std::size_t n) override { g_.sum(rank_, d, n); }
  void barrier() override {
    double x = 0;
    g_.sum(rank_, &x, 1);
  }

 private:
  ThreadGroup& g_;
  int rank_;
};

// Two tasks of `steps` steps; the losses and every parameter, then one predicted chunk.
struct DpRun {
  std::vector<double> losses;
  std::vector<float> params;
};
DpRun dp_run(PolicyLearner<float>& l, const std::vector<TaskData<float>>& tasks, int steps) {
  DpRun r;
  for (int t = 0; t < 2; ++t) {
    l.begin_task(tasks[static_cast<std::size_t>(t)]);
    for (int s = 0; s < steps; ++s) {
      const StepLosses L = l.train_step();
      for (double v : {L.total, L.new_task, L.replay, L.distill, L.ewc, L.aux}) r.losses.push_back(v);
      for (const auto& a : l.last_step_alphas()) r.losses.push_back(a.first + (a.second ? 10 : 0));  // every row's
    }
    l.end_task();
  }
  for (const auto& g : l.policy().params().groups()) r.params.insert(r.params.end(), g.value.data(), g.value.data() + g.size());
  if (ParamStore<float>* head = l.aux_head())
    for (const auto& g : head->groups()) r.params.insert(r.params.end(), g.value.data(), g.value.data() + g.size());
  const Mat<float> a = l.predict(tasks[0].samples[0].images.data(), "do the task", tasks[0].samples[0].state);
  r.params.insert(r.params.end(), a.data(), a.data() + a.size());
  return r;
}

}  // namespace

TEST_CASE("data parallel: batch slices cover the batch in near-equal contiguous pieces", "[lifelong][distributed]") {
  for (Index b : {1, 5, 16, 33})
    for (int k = 1; k <= std::min<Index>(b, 6); ++k) {
      Index next = 0, lo = b, hi = 0;
      for (int s = 0; s < k; ++s) {
        const BatchSlice sl = batch_slice(b, k, s);
        CHECK(sl.begin == next);
        next = sl.end;
        lo = std::min(lo, sl.size());
        hi = std::max(hi, sl.size());
      }
      CHECK(next == b);
      CHECK(hi - lo <= 1);
      CHECK(lo >= 1);
    }
  CHECK_THROWS_AS(batch_slice(3, 4, 0), Error);
  CHECK_THROWS_AS(batch_slice(8, 2, 2), Error);
  CHECK_THROWS_AS(batch_slice(8, 0, 0), Error);
}

TEST_CASE("data parallel: N processes reproduce micro_batches = N bit for bit; micro-batches match one batch to rounding",
          "[lifelong][distributed]") {
  Rng rng(31);
  const std::vector<TaskData<float>> plain_tasks = make_stream(rng, 6);
  const std::vector<TaskData<float>> aux_tasks = with_aux_targets(plain_tasks, rng);
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  // every path a slice takes apart: replay and distillation (lifelong_vla, lwf_lora), the
  // backbone (sft), EWC's penalty (added once, after the sum), Joint's sampling, the tied
  // gate's per-row alphas, the auxiliary head's store and its targets, augmented images
  struct DpCase {
    const char* method;
    bool aux, augment;
  };
  for (const DpCase c : {DpCase{"lifelong_vla", false, false}, DpCase{"er", false, true}, DpCase{"sft", false, false},
                         DpCase{"lwf_lora", false, false}, DpCase{"ewc", false, false}, DpCase{"joint", false, false},
                         DpCase{"lifelong_vla_tied_gate", false, false}, DpCase{"lifelong_vla", true, true}}) {
    const char* method = c.method;
    const std::vector<TaskData<float>>& tasks = c.aux ? aux_tasks : plain_tasks;
    LearnerConfig base = small_batches(4);
    if (c.aux) base.aux_weight = 0.1;
    if (c.augment) base.augment = ImageAugmentation::standard(stream_policy().image_size);
    for (int n : {2, 3}) {
      INFO(method << (c.aux ? " with the auxiliary loss" : "") << (c.augment ? " augmented" : "") << " on " << n
                  << " processes");
      LearnerConfig cfg = base;
      cfg.micro_batches = n;
      PolicyLearner<float> one(method_spec(method), stream_policy(), tok, cfg);
      const DpRun want = dp_run(one, tasks, 3);
      ThreadGroup group(n);
      std::vector<DpRun> got(static_cast<std::size_t>(n));
      std::vector<std::thread> members;
      for (int r = 0; r < n; ++r)
        members.emplace_back([&, r] {
          PolicyLearner<float> l(method_spec(method), stream_policy(), tok, base);
          l.set_communicator(std::make_shared<ThreadCommunicator>(group, r));
          CHECK(l.gradient_slices() == n);
          got[static_cast<std::size_t>(r)] = dp_run(l, tasks, 3);
        });
      for (std::thread& th : members) th.join();
      for (int r = 0; r < n; ++r) {
        CHECK(got[static_cast<std::size_t>(r)].params == want.params);
        CHECK(got[static_cast<std::size_t>(r)].losses == want.losses);
      }
    }
  }
  // one backward over the batch sums the same products in another order: the same gradient to
  // rounding, on task 1 and on a replay batch of task 2 (with distillation)
  for (const char* method : {"lifelong_vla", "sft"}) {
    INFO(method);
    std::vector<std::vector<Vec<float>>> grads;
    for (int k : {1, 2, 4}) {
      LearnerConfig cfg = small_batches(4);
      cfg.micro_batches = k;
      PolicyLearner<float> l(method_spec(method), stream_policy(), tok, cfg);
      l.begin_task(plain_tasks[0]);
      l.compute_gradients();
      std::vector<Vec<float>> g;
      for (const auto& grp : l.policy().params().groups()) g.push_back(grp.grad);
      l.train_step();
      l.end_task();
      l.begin_task(plain_tasks[1]);
      l.compute_gradients();
      for (const auto& grp : l.policy().params().groups()) g.push_back(grp.grad);
      grads.push_back(g);
    }
    for (std::size_t k = 1; k < grads.size(); ++k) {
      double scale = 0, diff = 0;
      for (std::size_t j = 0; j < grads[0].size(); ++j) {
        if (grads[0][j].size() == 0) continue;
        scale = std::max(scale, static_cast<double>(grads[0][j].cwiseAbs().maxCoeff()));
        diff = std::max(diff, static_cast<double>((grads[k][j] - grads[0][j]).cwiseAbs().maxCoeff()));
      }
      CHECK(scale > 0);
      CHECK(diff <= 1e-4 * scale);
    }
  }
}

TEST_CASE("data parallel: bad slice settings throw lvla::Error", "[lifelong][distributed][bad-input]") {
  WordTokenizer tok = WordTokenizer::build({"do the task"});
  LearnerConfig cfg = small_batches(4);
  cfg.micro_batches = 5;  // more than batch_current = 4
  CHECK_THROWS_AS(PolicyLearner<float>(method_spec("er"), stream_policy(), tok, cfg), Error);
  cfg.micro_batches = 0;
  CHECK_THROWS_AS(PolicyLearner<float>(method_spec("er"), stream_policy(), tok, cfg), Error);
  cfg.micro_batches = 2;
  CHECK_THROWS_AS(PolicyLearner<float>(method_spec("info_vla"), stream_policy(), tok, cfg), Error);
  PolicyLearner<float> er(method_spec("er"), stream_policy(), tok, cfg);
  ThreadGroup three(3);
  CHECK_THROWS_AS(er.set_communicator(std::make_shared<ThreadCommunicator>(three, 0)), Error);  // micro_batches 2
  PolicyLearner<float> info(method_spec("info_vla"), stream_policy(), tok, small_batches(4));
  ThreadGroup two(2);
  CHECK_THROWS_AS(info.set_communicator(std::make_shared<ThreadCommunicator>(two, 0)), Error);
  ThreadGroup five(5);
  PolicyLearner<float> sft(method_spec("sft"), stream_policy(), tok, small_batches(4));
  CHECK_THROWS_AS(sft.set_communicator(std::make_shared<ThreadCommunicator>(five, 0)), Error);  // 5 > batch of 4
  sft.set_communicator(nullptr);
  CHECK(sft.gradient_slices() == 1);
}
