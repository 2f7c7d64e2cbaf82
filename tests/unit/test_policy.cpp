// Tests of the pi0-style policy: a whole-model gradient check in double on a tiny config (the
// backbone, and the adapters on a frozen backbone), cached decoding against full recomputation,
// zero-initialised adapters, decoding from a cached prefix, checkpoints, a learning check and
// invalid input.
#include <catch2/catch.hpp>

#include <array>
#include <limits>
#include <cstring>
#include <functional>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>

#include "lvla/optim/optim.hpp"
#include "lvla/policy/policy.hpp"
#include "support/gradcheck.hpp"

using namespace lvla;
using lvla_test::grad_check;

namespace {

PolicyConfig tiny_config(AdapterKind kind = AdapterKind::None, bool adapt_prefix = false) {
  PolicyConfig c;
  c.image_size = 8;
  c.patch = 4;
  c.max_text_tokens = 3;
  c.state_dim = 3;
  c.action_dim = 2;
  c.horizon = 2;
  c.width = 8;
  c.heads = 2;
  c.prefix_layers = 2;
  c.decoder_layers = 2;
  c.mlp_hidden = 12;
  c.adapter.kind = kind;
  c.adapter.lora.rank = 2;
  c.adapter.lora.alpha = 2.0;
  c.adapter.gate_projection_dim = 4;
  c.adapter.max_experts = 2;
  c.adapter.rates.short_term = 1e-3;
  c.adapter.rates.long_term = 1e-4;
  c.adapt_prefix = adapt_prefix;
  return c;
}

WordTokenizer tiny_vocab() { return WordTokenizer::build({"pick the red cube", "push the blue cube"}); }

struct Images {
  std::vector<std::vector<std::uint8_t>> data;
  Images(Index n, Index bytes, Rng& rng) : data(static_cast<std::size_t>(n)) {
    for (auto& d : data) {
      d.resize(static_cast<std::size_t>(bytes));
      for (auto& v : d) v = static_cast<std::uint8_t>(rng.uniform_int(256));
    }
  }
};

template <class S>
PolicySample<S> raw_sample(const VlaPolicy<S>& p, const std::uint8_t* img, const std::string& text, Rng& rng,
                           bool replay = false) {
  PolicySample<S> s;
  s.images = img;
  s.text = p.encode_text(text);
  s.state = Vec<S>(p.config().state_dim);
  rng.fill_normal(s.state);
  s.actions = Mat<S>(p.config().horizon, p.config().action_dim);
  rng.fill_normal(s.actions);
  s.replay = replay;
  return s;
}

// Randomises every parameter of the listed groups (adapters included, so B != 0).
template <class S>
void randomize(VlaPolicy<S>& p, Rng& rng, double stddev = 0.3) {
  for (auto& g : p.params().groups()) rng.fill_normal(g.value, stddev);
}

// A weighted sum of the predicted velocities of two raw samples (tiny_config's shapes), the
// loss of the whole-model gradient checks.
struct RawBatchLoss {
  VlaPolicy<double>& p;
  Images imgs;
  std::vector<PolicySample<double>> batch;
  std::vector<double> times{0.3, 0.8};
  Mat<double> eps = Mat<double>(4, 2), w = Mat<double>(4, 2), v, target;
  PolicyWorkspace<double> ws;
  RawBatchLoss(VlaPolicy<double>& policy, Rng& rng) : p(policy), imgs(2, 8 * 8 * 3, rng) {
    batch = {raw_sample(p, imgs.data[0].data(), "pick the red cube", rng),
             raw_sample(p, imgs.data[1].data(), "push blue", rng)};
    rng.fill_normal(eps);
    rng.fill_normal(w);
  }
  double loss() {
    p.forward(batch, times, eps, v, target, ws);
    return (v.array() * w.array()).sum();
  }
  // the loss's gradients into a zeroed store
  void gradients() {
    loss();
    p.params().zero_grad();
    p.backward(w, ws);
  }
};

// The slow reference of act(): the same Euler loop from `scale` * eps (eps drawn from `rng` as
// act() draws it), recomputing the prefix and its keys/values at every step.
Mat<double> reference_chunk(const VlaPolicy<double>& p, const PolicySample<double>& s, Rng& rng, double scale = 1.0) {
  PolicyWorkspace<double> ws;
  Mat<double> x(p.config().horizon, p.config().action_dim), v;
  rng.fill_normal(x);
  x *= scale;
  const std::vector<double>& ts = p.scheduler().timesteps();
  for (std::size_t k = 0; k + 1 < ts.size(); ++k) {
    p.velocity({s}, x, {ts[k]}, v, ws);
    p.scheduler().step(x, v, ts[k], ts[k + 1], rng);
  }
  p.action_normalizer().unnormalize(x);
  return x;
}

}  // namespace

TEST_CASE("policy: whole-model gradient check of the backbone (double)", "[policy][grad]") {
  VlaPolicy<double> p(tiny_config(), tiny_vocab(), 3);
  Rng rng(4);
  randomize(p, rng);
  p.set_backbone_trainable(true);
  RawBatchLoss f(p, rng);
  auto loss = [&] { return f.loss(); };
  f.gradients();
  auto& g = p.params().group("backbone");
  const Vec<double> analytic = g.grad;
  REQUIRE(analytic.norm() > 0);
  auto r = grad_check(g.value.data(), analytic.data(), g.value.size(), loss);
  INFO(r.describe("policy backbone"));
  CHECK(r.max_rel_error < 1e-6);
}

TEST_CASE("policy: decoder-only fine-tuning: exact gradients of the action expert, none into the prefix", "[policy][grad]") {
  VlaPolicy<double> p(tiny_config(), tiny_vocab(), 3);
  Rng rng(4);
  randomize(p, rng);
  CHECK(p.trainable_parameters() == 0);
  p.set_decoder_trainable(true);
  CHECK(p.decoder_trainable());
  CHECK_FALSE(p.backbone_trainable());
  Index prefix_size = 0, expert_size = 0;
  for (const ParamTensorInfo& t : p.params().tensors())
    (t.name.rfind("prefix.", 0) == 0 ? prefix_size : expert_size) += t.size();
  REQUIRE(prefix_size > 0);
  REQUIRE(expert_size > 0);
  CHECK(p.trainable_parameters() == expert_size);
  RawBatchLoss f(p, rng);
  auto loss = [&] { return f.loss(); };
  f.gradients();
  auto& g = p.params().group("backbone");
  CHECK_FALSE(g.options.frozen);
  const Vec<double> analytic = g.grad;
  // the prefix is registered first, so the action expert is the group's tail
  Index expert_begin = g.size();
  for (const ParamTensorInfo& t : p.params().tensors())
    if (t.group == p.params().group_id("backbone") && t.name.rfind("prefix.", 0) != 0)
      expert_begin = std::min(expert_begin, t.offset);
  REQUIRE(expert_begin == prefix_size);
  CHECK(analytic.head(expert_begin).cwiseAbs().maxCoeff() == 0.0);
  REQUIRE(analytic.tail(g.size() - expert_begin).norm() > 0);
  // (one check over the whole tail: the finite differences' round-off is judged on the scale of
  // the largest gradient, as in the whole-backbone check above)
  auto r = grad_check(g.value.data() + expert_begin, analytic.data() + expert_begin, g.size() - expert_begin, loss);
  INFO(r.describe("policy action expert"));
  CHECK(r.max_rel_error < 1e-6);
  // one AdamW step moves the action expert and leaves the prefix bit-identical
  const Vec<double> before = g.value;
  AdamW<double> opt(p.params());
  f.gradients();
  opt.step(p.params());
  bool prefix_same = true, expert_moved = false;
  for (const ParamTensorInfo& t : p.params().tensors()) {
    if (t.group != p.params().group_id("backbone")) continue;
    const bool same = g.value.segment(t.offset, t.size()) == before.segment(t.offset, t.size());
    if (t.name.rfind("prefix.", 0) == 0) prefix_same = prefix_same && same;
    else expert_moved = expert_moved || !same;
  }
  CHECK(prefix_same);
  CHECK(expert_moved);
  p.set_decoder_trainable(false);
  CHECK(p.trainable_parameters() == 0);
  CHECK(p.params().group("backbone").options.frozen);
  // with adapters on the prefix too, those adapters still count as trained
  VlaPolicy<double> q(tiny_config(AdapterKind::Lora, true), tiny_vocab(), 3);
  const Index adapters = q.trainable_parameters();
  REQUIRE(adapters > 0);
  q.set_decoder_trainable(true);
  CHECK(q.trainable_parameters() == adapters + expert_size);
}

TEST_CASE("policy: the work a frozen backbone skips (dL/d action_in's input, dL/d normed prefix through k and v, "
          "a backward where nothing learns) leaves every learned gradient bit-identical", "[policy][grad]") {
  // Each skipped quantity is computed when the weights behind it train (the decoder made
  // trainable): the adapters' gradients must not change by a bit, while the newly trained
  // tensors get gradients, so the skipped work fed nothing that learns.
  for (AdapterKind kind : {AdapterKind::Lora, AdapterKind::DualLora}) {
    INFO(adapter_kind_name(kind));
    VlaPolicy<double> p(tiny_config(kind), tiny_vocab(), 3);
    Rng rng(4);
    randomize(p, rng);
    RawBatchLoss f(p, rng);
    std::vector<std::string> adapter_groups;
    for (const auto& g : p.params().groups())
      if (g.name != "backbone") adapter_groups.push_back(g.name);
    REQUIRE_FALSE(adapter_groups.empty());
    auto adapter_grads = [&] {
      std::vector<Vec<double>> v;
      for (const std::string& g : adapter_groups) v.push_back(p.params().group(g).grad);
      return v;
    };
    f.gradients();
    const std::vector<Vec<double>> frozen = adapter_grads();
    CHECK(p.params().group("backbone").grad.cwiseAbs().maxCoeff() == 0.0);
    p.set_decoder_trainable(true);
    f.gradients();
    CHECK(adapter_grads() == frozen);
    CHECK(p.params().grad("suffix.action_in.weight").norm() > 0);  // what d_cat was for
    bool decoder_norm_learns = false;  // what dL/d(normed prefix) is for (dm is null here)
    for (const ParamTensorInfo& t : p.params().tensors())
      if (t.name.rfind("decoder.", 0) == 0 && t.name.find("norm1") != std::string::npos)
        decoder_norm_learns = decoder_norm_learns || p.params().grad(t.name).norm() > 0;
    CHECK(decoder_norm_learns);
  }
  // kind none on a frozen backbone: nothing learns, so backward returns at once and leaves the
  // gradients as they were
  VlaPolicy<double> p(tiny_config(), tiny_vocab(), 3);
  Rng rng(5);
  randomize(p, rng);
  REQUIRE(p.trainable_parameters() == 0);
  RawBatchLoss f(p, rng);
  f.gradients();
  for (const auto& g : p.params().groups()) CHECK(g.grad.cwiseAbs().maxCoeff() == 0.0);
  p.set_decoder_trainable(true);
  f.gradients();
  CHECK(p.params().group("backbone").grad.norm() > 0);
}

TEST_CASE("policy: gradient check of dual gated adapters on a frozen backbone, mixed batch", "[policy][grad]") {
  VlaPolicy<double> p(tiny_config(AdapterKind::DualLora, true), tiny_vocab(), 5);
  Rng rng(6);
  randomize(p, rng);
  Images imgs(3, 8 * 8 * 3, rng);
  PolicyWorkspace<double> ws;
  // a replay sample from the prefix cache
  Mat<double> h_pre;
  std::vector<unsigned char> valid;
  Vec<double> ctx;
  TextTokens t2 = p.encode_text("pick red");
  p.make_prefix_cache(imgs.data[2].data(), t2, h_pre, valid, ctx, ws);
  PolicySample<double> rep;
  rep.h_pre = &h_pre;
  rep.prefix_valid = &valid;
  rep.context = &ctx;
  rep.state = Vec<double>(3);
  rng.fill_normal(rep.state);
  rep.actions = Mat<double>(2, 2);
  rng.fill_normal(rep.actions);
  rep.replay = true;
  std::vector<PolicySample<double>> batch{raw_sample(p, imgs.data[0].data(), "pick the red cube", rng), rep,
                                          raw_sample(p, imgs.data[1].data(), "push the blue cube", rng)};
  std::vector<double> times{0.3, 0.6, 0.9};
  Mat<double> eps(6, 2), w(6, 2), v, target;
  rng.fill_normal(eps);
  rng.fill_normal(w);
  auto loss = [&] {
    p.forward(batch, times, eps, v, target, ws);
    return (v.array() * w.array()).sum();
  };
  loss();
  p.params().zero_grad();
  p.backward(w, ws);
  REQUIRE(p.params().group("backbone").grad.norm() == 0.0);
  // Routing makes the analytic gradient of each pathway the gradient of its own samples'
  // terms only, so the check runs per pathway with the loss restricted to those samples.
  for (const char* group : {"gate"}) {
    auto& g = p.params().group(group);
    const Vec<double> analytic = g.grad;
    REQUIRE(analytic.norm() > 0);
    auto r = grad_check(g.value.data(), analytic.data(), g.value.size(), loss);
    INFO(r.describe(std::string("policy ") + group));
    CHECK(r.max_rel_error < 1e-6);
  }
  auto restricted = [&](bool replay_rows) {
    Mat<double> wm = w;
    for (Index i = 0; i < 3; ++i)
      if (batch[static_cast<std::size_t>(i)].replay != replay_rows) wm.middleRows(i * 2, 2).setZero();
    return wm;
  };
  for (auto pathway : {std::make_pair("lora_short", false), std::make_pair("lora_long", true)}) {
    const Mat<double> wm = restricted(pathway.second);
    p.params().zero_grad();
    loss();
    p.backward(w, ws);  // the full objective: routing keeps only this pathway's samples
    auto& g = p.params().group(pathway.first);
    const Vec<double> analytic = g.grad;
    REQUIRE(analytic.norm() > 0);
    auto only = [&] {
      p.forward(batch, times, eps, v, target, ws);
      return (v.array() * wm.array()).sum();
    };
    auto r = grad_check(g.value.data(), analytic.data(), g.value.size(), only);
    INFO(r.describe(std::string("policy ") + pathway.first));
    CHECK(r.max_rel_error < 1e-6);
  }
}

TEST_CASE("policy: cached-prefix decoding equals full recomputation at every denoising step, at every "
          "sampling temperature", "[policy]") {
  VlaPolicy<double> p(tiny_config(AdapterKind::Lora), tiny_vocab(), 7);
  Rng rng(8);
  randomize(p, rng);
  Images imgs(1, 8 * 8 * 3, rng);
  PolicySample<double> s = raw_sample(p, imgs.data[0].data(), "push the red cube", rng);
  PolicyWorkspace<double> ws;
  CHECK(p.sampling_temperature() == 1.0);
  for (double t : {1.0, 0.5, 0.0}) {  // act() at temperature t against the slow loop from t * eps
    p.set_sampling_temperature(t);
    Rng r1(11), r2(11);
    const Mat<double> chunk = p.act(s.images, s.text, s.state, r1, ws);
    const Mat<double> x = reference_chunk(p, s, r2, t);
    CHECK((chunk - x).norm() < 1e-12 * (1 + x.norm()));
  }
  // at 0 the flow-matching sampler is deterministic: other draws, the same chunk
  Rng a(1), b(2);
  const Mat<double> c0 = p.act(s.images, s.text, s.state, a, ws);
  CHECK(c0 == p.act(s.images, s.text, s.state, b, ws));
  p.set_sampling_temperature(1.0);
  Rng c(1), d(2);
  CHECK(p.act(s.images, s.text, s.state, c, ws) != p.act(s.images, s.text, s.state, d, ws));
  CHECK_THROWS_AS(p.set_sampling_temperature(-0.1), Error);
  CHECK_THROWS_AS(p.set_sampling_temperature(std::nan("")), Error);
  CHECK_THROWS_AS(p.set_sampling_temperature(11.0), Error);
}

TEST_CASE("policy: set_inference_steps samples on the finer grid, leaves the config and training alone",
          "[policy]") {
  VlaPolicy<double> p(tiny_config(AdapterKind::Lora), tiny_vocab(), 7);
  Rng rng(8);
  randomize(p, rng);
  Images imgs(1, 8 * 8 * 3, rng);
  PolicySample<double> s = raw_sample(p, imgs.data[0].data(), "push the red cube", rng);
  PolicyWorkspace<double> ws;
  const int trained = p.config().scheduler.inference_steps;
  CHECK(p.inference_steps() == trained);
  Rng d1(11);
  const Mat<double> coarse = p.act(s.images, s.text, s.state, d1, ws);
  p.set_inference_steps(25);
  CHECK(p.inference_steps() == 25);
  CHECK(p.scheduler().timesteps().size() == 26u);
  CHECK(p.config().scheduler.inference_steps == trained);  // what a checkpoint records
  Rng r1(11), r2(11);
  const Mat<double> fine = p.act(s.images, s.text, s.state, r1, ws);
  const Mat<double> x = reference_chunk(p, s, r2);  // the slow loop on the 25-step grid
  CHECK((fine - x).norm() < 1e-12 * (1 + x.norm()));
  CHECK((fine - coarse).norm() > 1e-9);  // the same noise integrated on another grid
  // the training objective does not depend on the grid
  std::vector<PolicySample<double>> batch{s};
  Mat<double> eps(p.config().horizon, p.config().action_dim), v1, v2, t1, t2;
  rng.fill_normal(eps);
  p.forward(batch, {0.3}, eps, v1, t1, ws);
  p.set_inference_steps(trained);
  p.forward(batch, {0.3}, eps, v2, t2, ws);
  CHECK(v1 == v2);
  CHECK(t1 == t2);
  Rng r3(11);
  CHECK(p.act(s.images, s.text, s.state, r3, ws) == coarse);
  CHECK_THROWS_AS(p.set_inference_steps(0), Error);
  CHECK(p.inference_steps() == trained);  // a refused call changes nothing
}

TEST_CASE("policy: zero-initialised adapters leave the frozen policy unchanged", "[policy]") {
  Rng rng(9);
  Images imgs(2, 8 * 8 * 3, rng);
  for (AdapterKind kind : {AdapterKind::Lora, AdapterKind::DualLora, AdapterKind::Experts}) {
    VlaPolicy<double> base(tiny_config(), tiny_vocab(), 21);
    VlaPolicy<double> adapted(tiny_config(kind, true), tiny_vocab(), 21);
    std::vector<PolicySample<double>> batch{raw_sample(base, imgs.data[0].data(), "pick red", rng),
                                            raw_sample(base, imgs.data[1].data(), "push blue cube", rng)};
    Mat<double> x(4, 2), v1, v2;
    rng.fill_normal(x);
    PolicyWorkspace<double> w1, w2;
    base.velocity(batch, x, {0.2, 0.7}, v1, w1);
    adapted.velocity(batch, x, {0.2, 0.7}, v2, w2);
    INFO("adapter kind " << adapter_kind_name(kind));
    CHECK((v1 - v2).norm() < 1e-12 * v1.norm());
  }
}

TEST_CASE("policy: decoding from a cached h_pre equals running the prefix encoder", "[policy]") {
  for (bool adapt_prefix : {false, true}) {
    VlaPolicy<double> p(tiny_config(AdapterKind::DualLora, adapt_prefix), tiny_vocab(), 13);
    Rng rng(14);
    randomize(p, rng);
    Images imgs(1, 8 * 8 * 3, rng);
    PolicySample<double> raw = raw_sample(p, imgs.data[0].data(), "pick the blue cube", rng);
    PolicyWorkspace<double> ws;
    Mat<double> h_pre;
    std::vector<unsigned char> valid;
    Vec<double> ctx;
    p.make_prefix_cache(raw.images, raw.text, h_pre, valid, ctx, ws);
    PolicySample<double> cached;
    cached.h_pre = &h_pre;
    cached.prefix_valid = &valid;
    cached.context = &ctx;
    cached.state = raw.state;
    Mat<double> x(2, 2), v_raw, v_cached;
    rng.fill_normal(x);
    p.velocity({raw}, x, {0.4}, v_raw, ws);
    p.velocity({cached}, x, {0.4}, v_cached, ws);
    CHECK((v_raw - v_cached).norm() < 1e-12 * v_raw.norm());
    // the gate context is the frozen backbone's pooled prefix: the same with or without adapters
    VlaPolicy<double> frozen(tiny_config(), tiny_vocab(), 13);
    frozen.params().group("backbone").value = p.params().group("backbone").value;
    Mat<double> hf;
    std::vector<unsigned char> vf;
    Vec<double> cf;
    frozen.make_prefix_cache(raw.images, raw.text, hf, vf, cf, ws);
    CHECK((cf - ctx).norm() < 1e-12 * cf.norm());
  }
}

TEST_CASE("policy: raw samples that bring their gate context train the same bits without the frozen pass; "
          "a row does not depend on the rest of the batch", "[policy]") {
  VlaPolicy<float> p(tiny_config(AdapterKind::DualLora, true), tiny_vocab(), 31);
  Rng rng(32);
  randomize(p, rng);
  Images imgs(4, 8 * 8 * 3, rng);
  PolicyWorkspace<float> ws;
  // three raw samples (one replayed) and one from the prefix cache
  std::vector<PolicySample<float>> batch{raw_sample(p, imgs.data[0].data(), "pick the red cube", rng),
                                         raw_sample(p, imgs.data[1].data(), "push the blue cube", rng, true),
                                         raw_sample(p, imgs.data[2].data(), "pick blue", rng)};
  Mat<float> h_pre;
  std::vector<unsigned char> valid;
  Vec<float> cached_ctx;
  p.make_prefix_cache(imgs.data[3].data(), p.encode_text("push red"), h_pre, valid, cached_ctx, ws);
  PolicySample<float> rep;
  rep.h_pre = &h_pre;
  rep.prefix_valid = &valid;
  rep.context = &cached_ctx;
  rep.state = batch[0].state;
  rep.actions = batch[0].actions;
  rep.replay = true;
  batch.push_back(rep);
  const std::vector<double> times{0.2, 0.5, 0.7, 0.9};
  Mat<float> eps(8, 2), w(8, 2);
  rng.fill_normal(eps);
  rng.fill_normal(w);
  auto run = [&](const std::vector<PolicySample<float>>& b, Mat<float>& v) {
    Mat<float> target;
    p.forward(b, times, eps, v, target, ws);
    p.params().zero_grad();
    p.backward(w, ws);
    std::vector<Vec<float>> g;
    for (const auto& grp : p.params().groups()) g.push_back(grp.grad);
    return g;
  };
  Mat<float> v0, v1, v2;
  const std::vector<Vec<float>> g0 = run(batch, v0);
  std::vector<Vec<float>> ctx;
  for (Index i = 0; i < 3; ++i) ctx.push_back(p.gate_context(batch[i].images, batch[i].text, ws));
  // gate_context is make_prefix_cache's context, bit for bit
  Mat<float> h;
  std::vector<unsigned char> m;
  Vec<float> c0;
  p.make_prefix_cache(batch[0].images, batch[0].text, h, m, c0, ws);
  CHECK(c0 == ctx[0]);
  std::vector<PolicySample<float>> given = batch;
  for (std::size_t i = 0; i < 3; ++i) given[i].context = &ctx[i];
  const std::vector<Vec<float>> g1 = run(given, v1);
  CHECK(v1 == v0);
  REQUIRE(g1.size() == g0.size());
  for (std::size_t k = 0; k < g0.size(); ++k) CHECK(g1[k] == g0[k]);
  CHECK(p.params().group("gate").grad.norm() > 0.0f);
  // the given context is what the gate reads: another one changes the prediction
  const Vec<float> other = ctx[1];
  given[0].context = &other;
  run(given, v2);
  CHECK(v2.topRows(2) != v0.topRows(2));
  // a trainable backbone recomputes the context (it moves with training): the given one is ignored
  p.set_backbone_trainable(true);
  run(batch, v0);
  run(given, v2);
  CHECK(v2 == v0);
  p.set_backbone_trainable(false);
  // a row's prediction does not depend on the other rows of the batch (raw and cached alike)
  Mat<float> t, v_sub;
  const std::vector<double> sub_times{times[1], times[3]};
  Mat<float> sub_eps(4, 2);
  sub_eps << eps.middleRows(2, 2), eps.middleRows(6, 2);
  p.forward({batch[1], batch[3]}, sub_times, sub_eps, v_sub, t, ws);
  p.forward(batch, times, eps, v0, t, ws);
  CHECK(v_sub.topRows(2) == v0.middleRows(2, 2));
  CHECK(v_sub.bottomRows(2) == v0.middleRows(6, 2));
  // a context of another width is refused
  const Vec<float> narrow = Vec<float>::Zero(3);
  given[0].context = &narrow;
  CHECK_THROWS_WITH(p.forward(given, times, eps, v2, t, ws), Catch::Contains("given context of raw sample"));
}

TEST_CASE("policy: the gate context averages the frozen prefix tokens PolicyConfig::gate_pool selects", "[policy]") {
  for (GatePool pool : {GatePool::All, GatePool::Text}) {
    PolicyConfig cfg = tiny_config(AdapterKind::DualLora);
    cfg.gate_pool = pool;
    VlaPolicy<double> p(cfg, tiny_vocab(), 21);
    Rng rng(22);
    randomize(p, rng);
    Images imgs(1, 8 * 8 * 3, rng);
    PolicyWorkspace<double> ws;
    Mat<double> h_pre;
    std::vector<unsigned char> valid;
    Vec<double> ctx;
    p.make_prefix_cache(imgs.data[0].data(), p.encode_text("pick red"), h_pre, valid, ctx, ws);
    // slow reference: the prefix is not adapted, so h_pre is the frozen prefix itself
    const Index ti = cfg.image_tokens();
    Vec<double> expect = Vec<double>::Zero(cfg.width);
    int count = 0;
    for (Index i = pool == GatePool::Text ? ti : 0; i < cfg.prefix_tokens(); ++i)
      if (valid[static_cast<std::size_t>(i)]) {
        expect += h_pre.row(i).transpose();
        ++count;
      }
    REQUIRE(count == (pool == GatePool::Text ? 2 : static_cast<int>(ti) + 2));  // "pick red": two words
    expect /= count;
    INFO(gate_pool_name(pool));
    CHECK((ctx - expect).norm() < 1e-12 * expect.norm());
  }
  // the choice travels with the config's JSON; files without it mean "all"
  PolicyConfig c = tiny_config(AdapterKind::DualLora);
  c.gate_pool = GatePool::Text;
  CHECK(PolicyConfig::from_json(c.to_json()).gate_pool == GatePool::Text);
  nlohmann::json old = c.to_json();
  old.erase("gate_pool");
  CHECK(PolicyConfig::from_json(old).gate_pool == GatePool::All);
  old["gate_pool"] = "mean";
  CHECK_THROWS_WITH(PolicyConfig::from_json(old), Catch::Contains("gate pool"));
}

TEST_CASE("policy: every scheduler field travels with the config's JSON", "[policy][io]") {
  // these came back as their defaults from a checkpoint before they were written
  PolicyConfig c = tiny_config(AdapterKind::DualLora);
  c.scheduler.time_beta_a = 2.25;
  c.scheduler.time_beta_b = 0.75;
  c.scheduler.time_min = 0.01;
  c.scheduler.cosine_offset = 0.02;
  c.scheduler.max_beta = 0.9;
  c.scheduler.clip_denoised = 1.0;
  const PolicyConfig r = PolicyConfig::from_json(c.to_json());
  CHECK(r.scheduler.time_beta_a == 2.25);
  CHECK(r.scheduler.time_beta_b == 0.75);
  CHECK(r.scheduler.time_min == 0.01);
  CHECK(r.scheduler.cosine_offset == 0.02);
  CHECK(r.scheduler.max_beta == 0.9);
  CHECK(r.scheduler.clip_denoised == 1.0);
  CHECK(r.to_json() == c.to_json());
  // files from before the fields read as the defaults; a wrong type is an error, not a default
  nlohmann::json old = c.to_json();
  for (const char* key : {"time_beta_a", "time_beta_b", "time_min", "cosine_offset", "max_beta", "clip_denoised"})
    old["scheduler"].erase(key);
  CHECK(PolicyConfig::from_json(old).to_json() == tiny_config(AdapterKind::DualLora).to_json());
  old["scheduler"]["time_min"] = "small";
  CHECK_THROWS_WITH(PolicyConfig::from_json(old), Catch::Contains("time_min"));
  old["scheduler"]["time_min"] = 1.5;  // and validate() bounds what a file says
  CHECK_THROWS_WITH(PolicyConfig::from_json(old), Catch::Contains("time_min"));
}

TEST_CASE("policy: pool_context checks the validity mask's width", "[policy][bad-input]") {
  const VlaPolicy<float> p(tiny_config(AdapterKind::DualLora), tiny_vocab(), 1);
  const Index tp = p.config().prefix_tokens();
  const Mat<float> h = Mat<float>::Ones(2 * tp, p.config().width);
  Mat<float> out;
  p.pool_context(h, Mask::Ones(2, tp), out);
  CHECK(out.rows() == 2);
  CHECK_THROWS_WITH(p.pool_context(h, Mask::Ones(2, tp - 1), out), Catch::Contains("valid"));
}

TEST_CASE("policy: checkpoints round-trip and reject other configs", "[policy][io]") {
  const std::string dir = (std::filesystem::temp_directory_path() / "lvla_policy_ckpt_test").string();
  std::filesystem::create_directories(dir);
  const std::string path = dir + "/policy.safetensors";
  VlaPolicy<float> p(tiny_config(AdapterKind::Lora), tiny_vocab(), 1);
  Rng rng(2);
  randomize(p, rng, 0.2);
  Mat<float> st(20, 3), ac(40, 2);
  rng.fill_normal(st);
  rng.fill_normal(ac);
  p.fit_normalizers(st, ac);
  p.save(path);
  const auto header = VlaPolicy<float>::read_checkpoint_header(path);
  VlaPolicy<float> q(header.first, header.second, 99);
  q.load(path);
  CHECK(q.params().group("backbone").value == p.params().group("backbone").value);
  CHECK(q.params().group("lora").value == p.params().group("lora").value);
  // from_checkpoint: the same policy in one call, whatever the parameters were initialised from
  const std::unique_ptr<VlaPolicy<float>> r = VlaPolicy<float>::from_checkpoint(path);
  CHECK(r->config().to_json() == p.config().to_json());
  CHECK(r->tokenizer().words() == p.tokenizer().words());
  for (const auto& g : p.params().groups()) CHECK(r->params().group(g.name).value == g.value);
  REQUIRE_THROWS_WITH(VlaPolicy<float>::from_checkpoint(dir + "/missing.safetensors"), Catch::Contains("missing.safetensors"));
  Images imgs(1, 8 * 8 * 3, rng);
  PolicySample<float> s = raw_sample(p, imgs.data[0].data(), "pick red", rng);
  PolicyWorkspace<float> w1, w2;
  Rng a(5), b(5);
  CHECK(p.act(s.images, s.text, s.state, a, w1) == q.act(s.images, s.text, s.state, b, w2));
  // backbone-only load into a model with other adapters
  VlaPolicy<float> dual(tiny_config(AdapterKind::DualLora), tiny_vocab(), 3);
  dual.load(path, true);
  CHECK(dual.params().group("backbone").value == p.params().group("backbone").value);
  // header and load from the file read once
  const SafetensorsContents contents = safetensors_load(path);
  const auto header2 = VlaPolicy<float>::read_checkpoint_header(contents, path);
  CHECK(header2.first.to_json() == header.first.to_json());
  CHECK(header2.second.words() == header.second.words());
  VlaPolicy<float> once(header2.first, header2.second, 98), dual2(tiny_config(AdapterKind::DualLora), tiny_vocab(), 4);
  once.load(contents, path);
  dual2.load(contents, path, true);
  for (const auto& g : p.params().groups()) CHECK(once.params().group(g.name).value == g.value);
  CHECK(dual2.params().group("backbone").value == p.params().group("backbone").value);
  REQUIRE_THROWS_WITH(dual2.load(contents, "named.safetensors"), Catch::Contains("named.safetensors"));
  // another config is an error naming the difference
  PolicyConfig wider = tiny_config(AdapterKind::Lora);
  wider.width = 16;
  VlaPolicy<float> w(wider, tiny_vocab(), 3);
  REQUIRE_THROWS_AS(w.load(path), Error);
  REQUIRE_THROWS_AS(dual.load(path), Error);  // full load needs the same adapters
  // not a policy file
  save_params(dir + "/plain.safetensors", p.params());
  REQUIRE_THROWS_WITH(q.load(dir + "/plain.safetensors"), Catch::Contains("not an lvla policy checkpoint"));
  REQUIRE_THROWS_WITH(VlaPolicy<float>::from_checkpoint(dir + "/plain.safetensors"),
                      Catch::Contains("not an lvla policy checkpoint"));
  std::filesystem::remove_all(dir);
}

TEST_CASE("policy: a checkpoint of a retired action frame is refused with a clear error", "[policy][io][bad-input]") {
  nlohmann::json j = tiny_config(AdapterKind::Lora).to_json();
  CHECK_FALSE(j.contains("action_frame"));
  j["action_frame"] = "delta";  // what every earlier delta checkpoint recorded: still read
  CHECK(PolicyConfig::from_json(j).to_json() == tiny_config(AdapterKind::Lora).to_json());
  for (const char* retired : {"absolute", "relative", "waypoint", "delta_waypoint"}) {
    j["action_frame"] = retired;
    CHECK_THROWS_WITH(PolicyConfig::from_json(j), Catch::Contains("was retired") && Catch::Contains(retired));
  }
}

TEST_CASE("policy: pi0's rotary positions make the prediction independent of the instruction's padding; "
          "checkpoints record the convention", "[policy][io]") {
  // The same weights with 3 and with 7 text slots (no parameter depends on the slot count):
  // with valid positions the velocity of a sample is the same (its padding takes no positions),
  // by index it is not (the suffix starts 4 positions later).
  for (const RotaryPositions positions : {RotaryPositions::Valid, RotaryPositions::Index}) {
    PolicyConfig short_text = tiny_config(), long_text = tiny_config();
    short_text.positions = long_text.positions = positions;
    long_text.max_text_tokens = 7;
    VlaPolicy<double> a(short_text, tiny_vocab(), 1), b(long_text, tiny_vocab(), 1);
    Rng rng(6);
    randomize(a, rng, 0.4);
    REQUIRE(a.params().groups().size() == b.params().groups().size());
    for (std::size_t g = 0; g < a.params().groups().size(); ++g) {
      REQUIRE(a.params().groups()[g].size() == b.params().groups()[g].size());
      b.params().groups()[g].value = a.params().groups()[g].value;
    }
    Images imgs(1, 8 * 8 * 3, rng);
    PolicySample<double> sa = raw_sample(a, imgs.data[0].data(), "push blue", rng);
    PolicySample<double> sb = sa;
    sb.text = b.encode_text("push blue");
    const std::vector<double> times{0.4};
    Mat<double> eps(2, 2), va, vb, ta, tb;
    rng.fill_normal(eps);
    PolicyWorkspace<double> wa, wb;
    a.forward({sa}, times, eps, va, ta, wa);
    b.forward({sb}, times, eps, vb, tb, wb);
    const double diff = (va - vb).cwiseAbs().maxCoeff();
    INFO(rotary_positions_name(positions) << ": max velocity difference " << diff);
    if (positions == RotaryPositions::Valid) CHECK(diff < 1e-12);
    else CHECK(diff > 1e-6);
  }
  // the config records the convention; files from before the field read as positions by index
  CHECK(PolicyConfig{}.positions == RotaryPositions::Valid);
  nlohmann::json j = tiny_config().to_json();
  CHECK(j.at("positions") == "valid");
  j.erase("positions");
  CHECK(PolicyConfig::from_json(j).positions == RotaryPositions::Index);
  j["positions"] = "sideways";
  CHECK_THROWS_WITH(PolicyConfig::from_json(j), Catch::Contains("sideways"));
  // a checkpoint of one convention does not load into a model of the other, saying why
  const std::string dir = (std::filesystem::temp_directory_path() / "lvla_policy_positions_test").string();
  std::filesystem::create_directories(dir);
  PolicyConfig old_cfg = tiny_config();
  old_cfg.positions = RotaryPositions::Index;
  VlaPolicy<float> old_policy(old_cfg, tiny_vocab(), 1);
  old_policy.save(dir + "/index.safetensors");
  CHECK(VlaPolicy<float>::read_checkpoint_header(dir + "/index.safetensors").first.positions == RotaryPositions::Index);
  VlaPolicy<float> fresh(tiny_config(AdapterKind::Lora), tiny_vocab(), 1);
  CHECK_THROWS_WITH(fresh.load(dir + "/index.safetensors", true),
                    Catch::Contains("rotary positions 'index'") && Catch::Contains("uses 'valid'"));
  std::filesystem::remove_all(dir);
}

TEST_CASE("policy: a gate override of 1 (0) leaves the short-term (long-term) pathway out of the prediction",
          "[policy][lora]") {
  VlaPolicy<float> p(tiny_config(AdapterKind::DualLora), tiny_vocab(), 1);
  Rng rng(12);
  randomize(p, rng, 0.3);
  Images imgs(1, 8 * 8 * 3, rng);
  const PolicySample<float> s = raw_sample(p, imgs.data[0].data(), "pick the red cube", rng);
  auto chunk = [&](VlaPolicy<float>& q, double override_alpha, bool merged = false) {
    PolicyWorkspace<float> ws;
    ws.adapters.gate_override = override_alpha;
    q.set_merged_sampling(merged);
    Rng r(3);
    return q.act(s.images, s.text, s.state, r, ws);
  };
  const Mat<float> learned = chunk(p, std::nan("")), long_only = chunk(p, 1.0), short_only = chunk(p, 0.0);
  CHECK((learned - long_only).cwiseAbs().maxCoeff() > 1e-4f);
  CHECK((learned - short_only).cwiseAbs().maxCoeff() > 1e-4f);
  // with the short-term pathway zeroed, alpha 1 predicts the same; with the long-term one zeroed, alpha 0
  for (const char* group : {AdapterGroups::short_term, AdapterGroups::long_term}) {
    VlaPolicy<float> q(tiny_config(AdapterKind::DualLora), tiny_vocab(), 1);
    for (std::size_t g = 0; g < p.params().groups().size(); ++g) q.params().groups()[g].value = p.params().groups()[g].value;
    q.params().group(group).value.setZero();
    const bool short_zeroed = std::string(group) == AdapterGroups::short_term;
    const double a = short_zeroed ? 1.0 : 0.0;
    INFO("zeroed " << group);
    CHECK((chunk(q, a) - (short_zeroed ? long_only : short_only)).cwiseAbs().maxCoeff() < 1e-5f);
    CHECK((chunk(q, a, true) - (short_zeroed ? long_only : short_only)).cwiseAbs().maxCoeff() < 1e-4f);  // merged too
    CHECK((chunk(q, std::nan("")) - learned).cwiseAbs().maxCoeff() > 1e-4f);
  }
  // out of range is an error; a training backward through an override is refused
  PolicyWorkspace<float> ws;
  ws.adapters.gate_override = 1.5;
  Rng r(3);
  CHECK_THROWS_WITH(p.act(s.images, s.text, s.state, r, ws), Catch::Contains("gate_override must be in [0, 1]"));
  ws.adapters.gate_override = 0.5;
  const std::vector<double> times{0.5};
  Mat<float> eps(2, 2), v, target;
  rng.fill_normal(eps);
  p.forward({s}, times, eps, v, target, ws);
  p.params().zero_grad();
  CHECK_THROWS_WITH(p.backward(Mat<float>::Ones(v.rows(), v.cols()), ws), Catch::Contains("gate_override set"));
}

TEST_CASE("policy: per-sample alpha_rows equal the per-batch override row by row and give the gate no gradient",
          "[policy][lora][grad]") {
  VlaPolicy<float> p(tiny_config(AdapterKind::DualLora), tiny_vocab(), 1);
  Rng rng(21);
  randomize(p, rng, 0.3);
  Images imgs(2, 8 * 8 * 3, rng);
  const PolicySample<float> s0 = raw_sample(p, imgs.data[0].data(), "pick the red cube", rng);
  const PolicySample<float> s1 = raw_sample(p, imgs.data[1].data(), "pick the red cube", rng);
  const Index h = p.config().horizon, a = p.config().action_dim;
  Mat<float> eps(2 * h, a), v, target;
  rng.fill_normal(eps);
  const std::vector<double> times{0.3, 0.7};
  // row by row: sample 0 at alpha 0 and sample 1 at alpha 1, as each alone with the override
  PolicyWorkspace<float> ws;
  ws.adapters.alpha_rows = {0.0, 1.0};
  p.forward({s0, s1}, times, eps, v, target, ws);
  for (int i = 0; i < 2; ++i) {
    PolicyWorkspace<float> one;
    one.adapters.gate_override = static_cast<double>(i);
    Mat<float> vi, ti;
    p.forward({i == 0 ? s0 : s1}, {times[static_cast<std::size_t>(i)]}, Mat<float>(eps.middleRows(i * h, h)), vi, ti, one);
    CHECK((vi - v.middleRows(i * h, h)).cwiseAbs().maxCoeff() < 1e-5f);
  }
  // backward: the gate gets nothing. Eq. 4 routes a current sample's loss to the short-term
  // pathway and a replayed one's to the long-term one; alpha 0 (1) leaves the long-term
  // (short-term) pathway out of a sample's prediction, so the opposite alphas leave both with none
  PolicySample<float> r1 = s1;
  r1.replay = true;
  auto grads = [&](int row, std::vector<double> alphas) {
    p.params().zero_grad();
    Mat<float> dv = Mat<float>::Zero(v.rows(), v.cols());
    dv.middleRows(row * h, h).setOnes();
    PolicyWorkspace<float> w;
    w.adapters.alpha_rows = std::move(alphas);
    Mat<float> vv, tt;
    p.forward({s0, r1}, times, eps, vv, tt, w);
    p.backward(dv, w);
    return std::array<float, 3>{p.params().group(AdapterGroups::short_term).grad.norm(),
                                p.params().group(AdapterGroups::long_term).grad.norm(),
                                p.params().group(AdapterGroups::gate).grad.norm()};
  };
  const std::array<float, 3> g0 = grads(0, {0.0, 1.0}), g1 = grads(1, {0.0, 1.0});
  CHECK(g0[0] > 0.0f);
  CHECK(g0[1] == 0.0f);
  CHECK(g1[0] == 0.0f);
  CHECK(g1[1] > 0.0f);
  CHECK(g0[2] == 0.0f);
  CHECK(g1[2] == 0.0f);
  const std::array<float, 3> h0 = grads(0, {1.0, 0.0}), h1 = grads(1, {1.0, 0.0}), m0 = grads(0, {0.5, 0.5});
  CHECK(h0[0] == 0.0f);
  CHECK(h1[1] == 0.0f);
  CHECK(h0[1] + h1[0] + h0[2] + h1[2] == 0.0f);
  CHECK(m0[0] > 0.0f);  // at 0.5 the current sample trains its pathway again
  CHECK(m0[2] == 0.0f);
  // bad input: one value per sample, each in [0, 1], not with gate_override
  PolicyWorkspace<float> bad;
  bad.adapters.alpha_rows = {0.0};
  CHECK_THROWS_WITH(p.forward({s0, s1}, times, eps, v, target, bad), Catch::Contains("1 values for a batch of 2"));
  bad.adapters.alpha_rows = {0.0, -0.1};
  CHECK_THROWS_WITH(p.forward({s0, s1}, times, eps, v, target, bad), Catch::Contains("alpha_rows[1] must be in [0, 1]"));
  bad.adapters.alpha_rows = {0.0, 1.0};
  bad.adapters.gate_override = 1.0;
  CHECK_THROWS_WITH(p.forward({s0, s1}, times, eps, v, target, bad), Catch::Contains("both gate_override and alpha_rows"));
}

TEST_CASE("augment_images: shift with edge fill and colour jitter against a slow reference; seeded; refusals",
          "[policy][augment]") {
  const Index size = 8, cams = 2, per = size * size * 3;
  Rng fill(4);
  std::vector<std::uint8_t> in(static_cast<std::size_t>(cams * per)), out(in.size()), again(in.size());
  for (std::uint8_t& v : in) v = static_cast<std::uint8_t>(fill.uniform_int(256));
  // nothing to do: an exact copy
  Rng r0(1);
  augment_images(in.data(), out.data(), cams, size, ImageAugmentation{}, r0);
  CHECK(out == in);
  // a shift alone: each camera is its input moved by one (dx, dy) in [-2, 2]^2, edges repeated
  ImageAugmentation shift;
  shift.max_shift = 2;
  Rng r1(2);
  augment_images(in.data(), out.data(), cams, size, shift, r1);
  int moved = 0;
  for (Index c = 0; c < cams; ++c) {
    int matches = 0;
    for (Index dy = -2; dy <= 2; ++dy)
      for (Index dx = -2; dx <= 2; ++dx) {
        bool same = true;
        for (Index y = 0; y < size && same; ++y)
          for (Index x = 0; x < size && same; ++x)
            for (int ch = 0; ch < 3 && same; ++ch) {
              const Index sy = std::min(std::max(y - dy, Index(0)), size - 1), sx = std::min(std::max(x - dx, Index(0)), size - 1);
              same = out[static_cast<std::size_t>(c * per + (y * size + x) * 3 + ch)] ==
                     in[static_cast<std::size_t>(c * per + (sy * size + sx) * 3 + ch)];
            }
        if (same) {
          ++matches;
          moved += (dx != 0 || dy != 0);
        }
      }
    CHECK(matches >= 1);
  }
  CHECK(moved >= 1);  // not every camera left in place
  // colour jitter by the formulas: brightness b, then saturation s around each pixel's grey, then
  // contrast k around the image's mean grey, with the generator's draws in that order
  ImageAugmentation jitter;
  jitter.brightness = 0.3;
  jitter.contrast = 0.2;
  jitter.saturation = 0.4;
  Rng r2(3), ref(3);
  augment_images(in.data(), out.data(), cams, size, jitter, r2);
  int worst = 0;
  for (Index c = 0; c < cams; ++c) {
    const double b = ref.uniform(0.7, 1.3), k = ref.uniform(0.8, 1.2), s = ref.uniform(0.6, 1.4);
    auto grey = [](double r, double g, double bl) { return 0.299 * r + 0.587 * g + 0.114 * bl; };
    double mean = 0;
    for (Index i = 0; i < size * size; ++i) {
      const std::uint8_t* p = in.data() + c * per + i * 3;
      mean += grey(b * p[0], b * p[1], b * p[2]) / static_cast<double>(size * size);
    }
    for (Index i = 0; i < size * size; ++i) {
      const std::uint8_t* p = in.data() + c * per + i * 3;
      const double g = grey(b * p[0], b * p[1], b * p[2]);
      for (int ch = 0; ch < 3; ++ch) {
        const double v = std::min(255.0, std::max(0.0, mean + k * (g + s * (b * p[ch] - g) - mean)));
        worst = std::max(worst, std::abs(int(std::lround(v)) - int(out[static_cast<std::size_t>(c * per + i * 3 + ch)])));
      }
    }
  }
  CHECK(worst == 0);
  // the same seed, the same images; another seed, others
  Rng r3(3), r4(4);
  augment_images(in.data(), again.data(), cams, size, jitter, r3);
  CHECK(again == out);
  augment_images(in.data(), again.data(), cams, size, jitter, r4);
  CHECK(again != out);
  // the standard setting and refusals
  CHECK(ImageAugmentation::standard(64).max_shift == 4);
  CHECK(ImageAugmentation::standard(8).max_shift == 1);
  ImageAugmentation bad;
  bad.max_shift = size;
  CHECK_THROWS_WITH(augment_images(in.data(), out.data(), cams, size, bad, r0), Catch::Contains("max_shift must be in [0, 8)"));
  bad = ImageAugmentation{};
  bad.contrast = 1.0;
  CHECK_THROWS_WITH(augment_images(in.data(), out.data(), cams, size, bad, r0), Catch::Contains("must be in [0, 1)"));
  CHECK_THROWS_WITH(augment_images(in.data(), in.data(), cams, size, jitter, r0), Catch::Contains("distinct"));
  CHECK_THROWS_WITH(augment_images(in.data(), out.data(), 0, size, jitter, r0), Catch::Contains("must be > 0"));
}

TEST_CASE("policy: configs read from files are strict and bounded", "[policy][io][bad-input]") {
  const nlohmann::json good = tiny_config(AdapterKind::Lora).to_json();
  CHECK(PolicyConfig::from_json(good).to_json() == good);
  auto with = [&](const char* key, const nlohmann::json& v) {
    nlohmann::json j = good;
    j[key] = v;
    return j;
  };
  CHECK_THROWS_WITH(PolicyConfig::from_json(with("mlp", 99)), Catch::Contains("'mlp' must be in [0, 3]"));
  CHECK_THROWS_WITH(PolicyConfig::from_json(with("width", 8.9)), Catch::Contains("'width' must be an integer"));
  CHECK_THROWS_WITH(PolicyConfig::from_json(with("width", (1ll << 32) + 5)), Catch::Contains("'width' must be in"));
  CHECK_THROWS_WITH(PolicyConfig::from_json(with("image_size", 9e98)), Catch::Contains("must be an integer"));
  CHECK_THROWS_WITH(PolicyConfig::from_json(with("width", 1 << 20)), Catch::Contains("width 1048576 is above the limit"));
  CHECK_THROWS_WITH(PolicyConfig::from_json(with("vocab_size", -3)), Catch::Contains("'vocab_size' must be in"));
  CHECK_THROWS_WITH(PolicyConfig::from_json(with("adapt_prefix", 1)), Catch::Contains("must be true or false"));
  nlohmann::json wide = with("width", 16384);
  wide["mlp_hidden"] = 65536;
  wide["heads"] = 8;
  CHECK_THROWS_WITH(PolicyConfig::from_json(wide), Catch::Contains("parameters, above the limit"));
  nlohmann::json norm;
  norm["kind"] = "zscore";
  norm["offset"] = {1e300};
  norm["scale"] = {1.0};
  CHECK_THROWS_WITH(Normalizer::from_json(norm), Catch::Contains("offsets must be finite"));
  norm["offset"] = {0.0};
  norm["scale"] = {"x"};
  CHECK_THROWS_WITH(Normalizer::from_json(norm), Catch::Contains("scales must be numbers"));
}

TEST_CASE("policy: a checkpoint that fails to load leaves the policy as it was", "[policy][io][bad-input]") {
  const std::string dir = (std::filesystem::temp_directory_path() / "lvla_policy_bad_ckpt").string();
  std::filesystem::create_directories(dir);
  VlaPolicy<float> p(tiny_config(AdapterKind::Lora), tiny_vocab(), 1);
  Rng rng(4);
  randomize(p, rng, 0.2);
  p.save(dir + "/good.safetensors");
  const SafetensorsContents good = safetensors_load(dir + "/good.safetensors");
  VlaPolicy<float> q(tiny_config(AdapterKind::Lora), tiny_vocab(), 7);
  const Vec<float> before = q.params().group("backbone").value;
  auto crafted = [&](const std::function<void(SafetensorsContents&)>& edit) {
    SafetensorsContents f = good;
    edit(f);
    safetensors_save(dir + "/bad.safetensors", f.tensors, f.metadata);
    return dir + "/bad.safetensors";
  };
  // no normalisers; normalisers that overflow act(); a NaN weight
  CHECK_THROWS_WITH(q.load(crafted([](SafetensorsContents& f) { f.metadata.erase("lvla.normalizers"); })),
                    Catch::Contains("no 'lvla.normalizers'"));
  CHECK_THROWS_WITH(q.load(crafted([](SafetensorsContents& f) {
                      nlohmann::json n = nlohmann::json::parse(f.metadata["lvla.normalizers"]);
                      n["state"]["offset"][0] = 1e300;
                      f.metadata["lvla.normalizers"] = n.dump();
                    })),
                    Catch::Contains("bad normaliser metadata") && Catch::Contains("offsets must be finite"));
  CHECK_THROWS_WITH(q.load(crafted([](SafetensorsContents& f) {
                      NamedTensor& t = f.tensors.front();
                      const float nan = std::numeric_limits<float>::quiet_NaN();
                      std::memcpy(t.bytes.data() + 4, &nan, 4);
                    })),
                    Catch::Contains("holds NaN or Inf") && Catch::Contains(good.tensors.front().name));
  CHECK(q.params().group("backbone").value == before);  // nothing of the failed loads stayed
  q.load(dir + "/good.safetensors");
  CHECK(q.params().group("backbone").value == p.params().group("backbone").value);
  std::filesystem::remove_all(dir);
}

TEST_CASE("policy: the gate's context standardisation is saved, loaded and copied", "[policy][io]") {
  const std::string dir = (std::filesystem::temp_directory_path() / "lvla_policy_gate_ctx_test").string();
  std::filesystem::create_directories(dir);
  VlaPolicy<float> p(tiny_config(AdapterKind::DualLora), tiny_vocab(), 1);
  Rng rng(3);
  randomize(p, rng, 0.2);
  REQUIRE(p.gate() != nullptr);
  Vec<float> center(p.config().width);
  rng.fill_normal(center);
  p.gate()->set_context_normalization(center, 2.5f);
  p.save(dir + "/with.safetensors");
  VlaPolicy<float> q(tiny_config(AdapterKind::DualLora), tiny_vocab(), 9);
  q.load(dir + "/with.safetensors");
  REQUIRE(q.gate()->context_normalized());
  CHECK(q.gate()->context_center() == center);
  CHECK(q.gate()->context_spread() == 2.5f);
  Images imgs(1, 8 * 8 * 3, rng);
  PolicySample<float> s = raw_sample(p, imgs.data[0].data(), "pick red", rng);
  PolicyWorkspace<float> w1, w2;
  Rng a(5), b(5);
  CHECK(p.act(s.images, s.text, s.state, a, w1) == q.act(s.images, s.text, s.state, b, w2));
  // a file without it (older, or never fitted) loads as raw contexts
  VlaPolicy<float> raw(tiny_config(AdapterKind::DualLora), tiny_vocab(), 1);
  raw.save(dir + "/without.safetensors");
  q.load(dir + "/without.safetensors");
  CHECK_FALSE(q.gate()->context_normalized());
  q.copy_from(p);
  CHECK(q.gate()->context_normalized());
  CHECK(q.gate()->context_center() == center);
  // the standardisation matters: without it the same parameters act differently
  q.gate()->clear_context_normalization();
  Rng c1(5), c2(5);
  PolicyWorkspace<float> w3, w4;
  CHECK(q.act(s.images, s.text, s.state, c1, w3) != p.act(s.images, s.text, s.state, c2, w4));
  // bad metadata is an error naming the file
  raw.save(dir + "/bad.safetensors", {{"lvla.gate_context", "{not json"}});
  REQUIRE_THROWS_WITH(q.load(dir + "/bad.safetensors"), Catch::Contains("bad gate context metadata"));
  raw.save(dir + "/short.safetensors", {{"lvla.gate_context", R"({"center": [1, 2], "spread": 1})"}});
  REQUIRE_THROWS_WITH(q.load(dir + "/short.safetensors"), Catch::Contains("gate context center has 2 values"));
  const std::vector<double> zeros(static_cast<std::size_t>(p.config().width), 0.0);
  raw.save(dir + "/neg.safetensors", {{"lvla.gate_context", nlohmann::json{{"center", zeros}, {"spread", -1.0}}.dump()}});
  REQUIRE_THROWS_WITH(q.load(dir + "/neg.safetensors"), Catch::Contains("spread must be finite and > 0"));
  std::filesystem::remove_all(dir);
}

TEST_CASE("policy: learns a language-conditioned mapping from images", "[policy]") {
  // Two coloured 4x4 squares (red, blue) at random places on a 16x16 image; the instruction
  // names one colour; the action (2-D, constant over the chunk) is that square's position.
  PolicyConfig c;
  c.image_size = 16;
  c.patch = 4;
  c.max_text_tokens = 4;
  c.state_dim = 1;
  c.action_dim = 2;
  c.horizon = 2;
  c.width = 32;
  c.heads = 2;
  c.prefix_layers = 2;
  c.decoder_layers = 2;
  c.mlp_hidden = 64;
  c.action_normalization = NormalizationKind::None;
  c.state_normalization = NormalizationKind::None;
  WordTokenizer tok = WordTokenizer::build({"go to the red square", "go to the blue square"});
  VlaPolicy<float> p(c, tok, 1);
  p.set_backbone_trainable(true);
  p.params().group("backbone").options.lr = 2e-3;
  Rng rng(3);
  struct Example {
    std::vector<std::uint8_t> img;
    std::string text;
    Mat<float> action;
  };
  auto make = [&]() {
    Example e;
    e.img.assign(16 * 16 * 3, 20);
    int cells[2];
    cells[0] = static_cast<int>(rng.uniform_int(16));
    do cells[1] = static_cast<int>(rng.uniform_int(16));
    while (cells[1] == cells[0]);
    for (int k = 0; k < 2; ++k) {
      const int cy = cells[k] / 4, cx = cells[k] % 4;
      for (int y = 0; y < 4; ++y)
        for (int x = 0; x < 4; ++x) {
          std::uint8_t* px = &e.img[static_cast<std::size_t>(((cy * 4 + y) * 16 + cx * 4 + x) * 3)];
          px[0] = k == 0 ? 230 : 20;
          px[2] = k == 1 ? 230 : 20;
        }
    }
    const int which = static_cast<int>(rng.uniform_int(2));
    e.text = which == 0 ? "go to the red square" : "go to the blue square";
    e.action = Mat<float>(2, 2);
    for (int h = 0; h < 2; ++h) {
      e.action(h, 0) = (cells[which] % 4) / 1.5f - 1.0f;
      e.action(h, 1) = (cells[which] / 4) / 1.5f - 1.0f;
    }
    return e;
  };
  AdamW<float> opt(p.params());
  PolicyWorkspace<float> ws;
  const auto t0 = std::chrono::steady_clock::now();
  const int steps = 600, batch = 16;
  Vec<float> weights = Vec<float>::Constant(batch, 1.0f / batch);
  for (int step = 0; step < steps; ++step) {
    std::vector<Example> ex;
    std::vector<PolicySample<float>> b;
    for (int i = 0; i < batch; ++i) ex.push_back(make());
    for (int i = 0; i < batch; ++i) {
      PolicySample<float> s;
      s.images = ex[static_cast<std::size_t>(i)].img.data();
      s.text = p.encode_text(ex[static_cast<std::size_t>(i)].text);
      s.state = Vec<float>::Zero(1);
      s.actions = ex[static_cast<std::size_t>(i)].action;
      b.push_back(s);
    }
    p.params().zero_grad();
    p.train_step(b, weights, rng, ws);
    clip_grad_norm(p.params(), 1.0);
    opt.step(p.params(), std::min(1.0, (step + 1) / 50.0));
  }
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  // evaluation: sampled chunks against the target; the baseline predicts the mean position 0
  double err = 0, base = 0;
  const int n_eval = 100;
  for (int i = 0; i < n_eval; ++i) {
    Example e = make();
    Mat<float> a = p.act(e.img.data(), p.encode_text(e.text), Vec<float>::Zero(1), rng, ws);
    err += (a - e.action).squaredNorm() / 4;
    base += e.action.squaredNorm() / 4;
  }
  std::printf("policy learning check: MSE %.4f vs %.4f predicting the mean (%.1f s of training)\n", err / n_eval,
              base / n_eval, secs);
  CHECK(err < 0.15 * base);
}

TEST_CASE("policy: invalid input throws lvla::Error", "[policy][bad-input]") {
  PolicyConfig bad = tiny_config();
  bad.patch = 3;  // 8 is not a multiple of 3
  REQUIRE_THROWS_AS(VlaPolicy<float>(bad, tiny_vocab()), Error);
  bad = tiny_config();
  bad.cameras = 3;
  REQUIRE_THROWS_AS(VlaPolicy<float>(bad, tiny_vocab()), Error);
  bad = tiny_config(AdapterKind::DualLora);
  bad.adapter.rates.long_term = 1.0;  // eta_lg must be below eta_sh
  REQUIRE_THROWS_AS(VlaPolicy<float>(bad, tiny_vocab()), Error);

  VlaPolicy<float> p(tiny_config(), tiny_vocab(), 1);
  Rng rng(1);
  Images imgs(1, 8 * 8 * 3, rng);
  PolicySample<float> s = raw_sample(p, imgs.data[0].data(), "pick red", rng);
  PolicyWorkspace<float> ws;
  Vec<float> short_state(2);
  REQUIRE_THROWS_AS(p.act(s.images, s.text, short_state, rng, ws), Error);
  TextTokens long_text;
  long_text.ids.assign(5, 2);
  long_text.valid.assign(5, 1);
  REQUIRE_THROWS_AS(p.act(s.images, long_text, s.state, rng, ws), Error);
  std::vector<double> times{0.5};
  Mat<float> eps(2, 2), v, target;
  eps.setZero();
  PolicySample<float> both = s;
  Mat<float> h(p.config().prefix_tokens(), p.config().width);
  both.h_pre = &h;
  REQUIRE_THROWS_AS(p.forward({both}, times, eps, v, target, ws), Error);
  PolicySample<float> wrong_actions = s;
  wrong_actions.actions = Mat<float>(3, 2);
  REQUIRE_THROWS_AS(p.forward({wrong_actions}, times, eps, v, target, ws), Error);
  REQUIRE_THROWS_AS(p.forward({s}, {0.1, 0.2}, eps, v, target, ws), Error);
  REQUIRE_THROWS_AS(p.forward({}, {}, eps, v, target, ws), Error);
  // unknown words map to the unknown token
  TextTokens t = p.encode_text("grasp the zebra");
  CHECK(t.ids[0] == WordTokenizer::kUnknown);
  // sorted vocabulary: <pad> <unk> blue cube pick push red the
  CHECK(t.ids[1] == 7);
  CHECK(t.ids[2] == WordTokenizer::kUnknown);
  REQUIRE_THROWS_AS(WordTokenizer::from_json("{not json"), Error);
  REQUIRE_THROWS_AS(WordTokenizer::from_json("[\"a\", \"b\"]"), Error);
}

TEST_CASE("policy: z-score and quantile normalisers fit, invert and serialise", "[policy]") {
  Rng rng(12);
  Mat<double> data(1000, 3);
  for (Index i = 0; i < 1000; ++i) {
    data(i, 0) = rng.normal(5.0, 2.0);
    data(i, 1) = rng.uniform(-3.0, 1.0);
    data(i, 2) = 7.0;  // constant feature: centred, not scaled
  }
  const Normalizer z = Normalizer::fit<double>(NormalizationKind::ZScore, data);
  Mat<double> x = data;
  z.normalize(x);
  CHECK(x.col(0).mean() == Approx(0.0).margin(1e-12));
  CHECK((x.col(0).array() - x.col(0).mean()).square().mean() == Approx(1.0).epsilon(1e-9));
  CHECK(x.col(2).cwiseAbs().maxCoeff() == Approx(0.0).margin(1e-12));
  z.unnormalize(x);
  CHECK((x - data).cwiseAbs().maxCoeff() < 1e-12);
  const Normalizer q = Normalizer::fit<double>(NormalizationKind::Quantile, data);
  Mat<double> y = data;
  q.normalize(y);
  // [q01, q99] maps to [-1, 1]: 98% of the uniform column lies inside
  const double inside = (y.col(1).array().abs() <= 1.0).cast<double>().mean();
  CHECK(inside == Approx(0.98).margin(0.005));
  const Normalizer back = Normalizer::from_json(q.to_json());
  Mat<double> y2 = data;
  back.normalize(y2);
  CHECK((y2 - y).cwiseAbs().maxCoeff() == 0.0);
  REQUIRE_THROWS_AS(normalization_from_name("minmax"), Error);
  Mat<double> wrong(2, 4);
  REQUIRE_THROWS_AS(z.normalize(wrong), Error);
  // statistics a checkpoint could not hold are refused at the fit, not when the file is loaded
  Mat<double> huge = data;
  huge.col(1).array() += 3e6;
  REQUIRE_THROWS_WITH(Normalizer::fit<double>(NormalizationKind::ZScore, huge), Catch::Contains("feature 1"));
}

TEST_CASE("policy: the scheduler is swapped by config (DDIM and DDPM heads)", "[policy]") {
  for (SchedulerKind kind : {SchedulerKind::DDIM, SchedulerKind::DDPM}) {
    PolicyConfig c = tiny_config();
    c.scheduler.kind = kind;
    c.scheduler.train_steps = 20;
    c.scheduler.inference_steps = 5;
    VlaPolicy<double> p(c, tiny_vocab(), 2);
    Rng rng(3);
    Images imgs(2, 8 * 8 * 3, rng);
    std::vector<PolicySample<double>> batch{raw_sample(p, imgs.data[0].data(), "pick red", rng),
                                            raw_sample(p, imgs.data[1].data(), "push blue", rng)};
    PolicyWorkspace<double> ws;
    p.set_backbone_trainable(true);
    p.params().zero_grad();
    const double loss = p.train_step(batch, Vec<double>::Constant(2, 0.5), rng, ws);
    CHECK(std::isfinite(loss));
    CHECK(p.params().group("backbone").grad.norm() > 0);
    const Mat<double> a = p.act(batch[0].images, batch[0].text, batch[0].state, rng, ws);
    CHECK(a.rows() == c.horizon);
    CHECK(a.allFinite());
    // the config round-trips through a checkpoint header with its scheduler
    CHECK(PolicyConfig::from_json(c.to_json()).to_json() == c.to_json());
  }
}

TEST_CASE("policy: temporal ensembling averages the chunks that cover a step", "[policy][ensemble]") {
  // three chunks of H = 3, A = 2 predicted at steps 0, 1, 2; chunk c's row k is c * 10 + k
  auto chunk = [](int c) {
    Mat<double> m(3, 2);
    for (int k = 0; k < 3; ++k) m.row(k) << c * 10 + k, -(c * 10 + k);
    return m;
  };
  const double m = 0.3;
  TemporalEnsemble<double> te(m);
  te.add(chunk(0));
  Mat<double> a = te.next();  // step 0: chunk 0 alone, row 0
  CHECK(a(0, 0) == Approx(0.0));
  te.add(chunk(1));
  a = te.next();  // step 1: chunk 0 row 1 (age 1), chunk 1 row 0 (age 0)
  double w0 = std::exp(-m * 1), w1 = 1.0;
  CHECK(a(0, 0) == Approx((w0 * 1 + w1 * 10) / (w0 + w1)));
  CHECK(a(0, 1) == Approx(-(w0 * 1 + w1 * 10) / (w0 + w1)));
  te.add(chunk(2));
  a = te.next();  // step 2: rows 2, 1, 0 of chunks 0, 1, 2
  const double e2 = std::exp(-2 * m), e1 = std::exp(-m);
  CHECK(a(0, 0) == Approx((e2 * 2 + e1 * 11 + 20) / (e2 + e1 + 1)));
  REQUIRE(te.size() == 3);
  a = te.next();  // step 3: chunk 0 expired; rows 2 and 1 of chunks 1 and 2 (ages 2, 1)
  CHECK(te.size() == 2);
  CHECK(a(0, 0) == Approx((e2 * 12 + e1 * 21) / (e2 + e1)));
  a = te.next();  // step 4: chunk 2 row 2 alone
  CHECK(a(0, 0) == Approx(22.0));
  CHECK_THROWS_AS(te.next(), Error);  // nothing covers step 5

  // m = 0 is the plain mean; a large m executes the newest chunk; a negative m favours the oldest
  for (double mm : {0.0, 40.0, -40.0}) {
    TemporalEnsemble<double> t2(mm);
    t2.add(chunk(0));
    t2.next();
    t2.add(chunk(1));
    const double v = t2.next()(0, 0);
    if (mm == 0.0) CHECK(v == Approx((1 + 10) / 2.0));
    if (mm > 0) CHECK(v == Approx(10.0).margin(1e-9));
    if (mm < 0) CHECK(v == Approx(1.0).margin(1e-9));
  }
  // long chunks with the strongest oldest-first decay: the weights stay finite
  {
    TemporalEnsemble<double> t3(-50.0);
    Mat<double> big = Mat<double>::Constant(40, 2, 1.5);
    for (int k = 0; k < 30; ++k) {
      t3.add(big);
      const Mat<double> v = t3.next();
      REQUIRE(std::isfinite(v(0, 0)));
      CHECK(v(0, 0) == Approx(1.5));
    }
  }
  // reset forgets the episode
  te.reset();
  CHECK(te.size() == 0);
  CHECK_THROWS_AS(te.next(), Error);
}

TEST_CASE("policy: temporal ensembling rejects bad input", "[policy][ensemble][bad-input]") {
  CHECK_THROWS_AS(TemporalEnsemble<float>(std::nan("")), Error);
  CHECK_THROWS_AS(TemporalEnsemble<float>(51.0), Error);
  TemporalEnsemble<float> te(0.1);
  CHECK_THROWS_AS(te.add(Mat<float>()), Error);
  te.add(Mat<float>::Zero(4, 7));
  CHECK_THROWS_AS(te.add(Mat<float>::Zero(4, 7)), Error);  // a second chunk at the same step
  te.next();
  CHECK_THROWS_AS(te.add(Mat<float>::Zero(3, 7)), Error);  // another shape
  CHECK_NOTHROW(te.add(Mat<float>::Zero(4, 7)));
}

TEST_CASE("policy: act_batch equals act() of each observation bit for bit; the denoising steps by hand", "[policy]") {
  // Three configs: tiny; wider (attention rows of 19 keys: packets start at other offsets in a
  // batch); odd widths with LayerNorm and SwiGLU (rows not a whole number of SIMD packets). The
  // rows of every product, softmax, activation, norm and gate fall elsewhere in the batch than
  // alone (core/lanes.hpp, gemm_row_group).
  PolicyConfig wide = tiny_config();
  wide.image_size = 16;
  wide.width = 64;
  wide.mlp_hidden = 160;
  wide.horizon = 8;
  wide.action_dim = 7;
  wide.heads = 4;
  PolicyConfig odd = tiny_config();
  odd.image_size = 12;
  odd.width = 40;
  odd.heads = 4;
  odd.mlp_hidden = 24;
  odd.horizon = 3;
  odd.action_dim = 5;
  odd.mlp = MlpKind::SwiGLU;
  odd.norm = NormKind::LayerNorm;
  for (const int shape : {0, 1, 2})
    for (AdapterKind kind : {AdapterKind::None, AdapterKind::Lora, AdapterKind::DualLora, AdapterKind::Experts})
      for (SchedulerKind sched : {SchedulerKind::FlowMatching, SchedulerKind::DDPM}) {
        const bool big = shape == 1;
        PolicyConfig c = shape == 2 ? odd : big ? wide : tiny_config();
        c.adapter.kind = kind;
        c.adapt_prefix = kind == AdapterKind::DualLora;
        c.scheduler.kind = sched;
        if (sched == SchedulerKind::DDPM) {
          c.scheduler.train_steps = 20;
          c.scheduler.inference_steps = 4;
        }
        VlaPolicy<float> p(c, tiny_vocab(), 3);
        Rng rng(4);
        randomize(p, rng, 0.2);
        const Index bytes = c.cameras * c.image_size * c.image_size * 3;
        Images imgs(9, bytes, rng);
        const char* texts[] = {"pick the red cube", "push blue", "the cube"};
        std::vector<PolicySample<float>> obs;
        for (int i = 0; i < 9; ++i) obs.push_back(raw_sample(p, imgs.data[static_cast<std::size_t>(i)].data(), texts[i % 3], rng));
        PolicyWorkspace<float> ws, ws1;
        for (std::size_t b : {std::size_t(1), std::size_t(2), std::size_t(5), std::size_t(9)}) {
          std::vector<PolicySample<float>> part(obs.begin(), obs.begin() + static_cast<long>(b));
          std::vector<Rng> gens, lone;
          for (std::size_t i = 0; i < b; ++i) gens.emplace_back(100 + i), lone.emplace_back(100 + i);
          std::vector<Rng*> ptrs;
          for (Rng& g : gens) ptrs.push_back(&g);
          const std::vector<Mat<float>> chunks = p.act_batch(part, ptrs, ws);
          REQUIRE(chunks.size() == b);
          for (std::size_t i = 0; i < b; ++i) {
            INFO("config " << (shape == 2 ? "odd" : big ? "wide" : "tiny") << ", adapters " << adapter_kind_name(kind) << ", scheduler "
                           << static_cast<int>(sched) << ", batch " << b << ", observation " << i);
            const Mat<float> one = p.act(part[i].images, part[i].text, part[i].state, lone[i], ws1);
            CHECK(chunks[i] == one);
            CHECK(gens[i].next_u64() == lone[i].next_u64());  // each generator advanced as act()'s
          }
        }
        // merged sampling: within float rounding of the unmerged chunks, still batch-invariant
        // bit for bit; experts have no merged form and keep their bits
        std::vector<PolicySample<float>> part(obs.begin(), obs.begin() + 5);
        std::vector<Rng> g_un, g_m, g_lone;
        for (int i = 0; i < 5; ++i) g_un.emplace_back(200 + i), g_m.emplace_back(200 + i), g_lone.emplace_back(200 + i);
        std::vector<Rng*> p_un, p_m;
        for (int i = 0; i < 5; ++i) p_un.push_back(&g_un[static_cast<std::size_t>(i)]), p_m.push_back(&g_m[static_cast<std::size_t>(i)]);
        const std::vector<Mat<float>> unmerged = p.act_batch(part, p_un, ws);
        p.set_merged_sampling(true);
        const std::vector<Mat<float>> merged = p.act_batch(part, p_m, ws);
        const bool mergeable = kind == AdapterKind::Lora || kind == AdapterKind::DualLora;
        CHECK(ws.merged.entries.empty() == !mergeable);
        for (std::size_t i = 0; i < 5; ++i) {
          INFO("merged: config " << shape << ", adapters " << adapter_kind_name(kind) << ", scheduler "
                                 << static_cast<int>(sched) << ", observation " << i);
          if (mergeable) CHECK((merged[i] - unmerged[i]).norm() <= 1e-4f * (1 + unmerged[i].norm()));
          else CHECK(merged[i] == unmerged[i]);
          CHECK(merged[i] == p.act(part[i].images, part[i].text, part[i].state, g_lone[i], ws1));
        }
        p.set_merged_sampling(false);
      }
  // by hand: begin_sampling, initial_noise, the steps: act_batch's chunks, bit for bit
  VlaPolicy<float> p(tiny_config(AdapterKind::DualLora), tiny_vocab(), 5);
  Rng rng(6);
  randomize(p, rng, 0.2);
  Images imgs(3, 8 * 8 * 3, rng);
  std::vector<PolicySample<float>> obs;
  for (int i = 0; i < 3; ++i) obs.push_back(raw_sample(p, imgs.data[static_cast<std::size_t>(i)].data(), "pick red", rng));
  PolicyWorkspace<float> ws;
  Rng g0(1), g1(2), g2(3), h0(1), h1(2), h2(3);
  const std::vector<Mat<float>> chunks = p.act_batch(obs, {&g0, &g1, &g2}, ws);
  const std::vector<Rng*> gens{&h0, &h1, &h2};
  p.begin_sampling(obs, ws);
  Mat<float> x(3 * 2, 2);
  p.initial_noise(x, gens);
  REQUIRE(p.timesteps().size() == static_cast<std::size_t>(p.inference_steps()) + 1);
  for (int k = 0; k < p.inference_steps(); ++k) p.denoise_step(x, k, gens, ws);
  for (Index i = 0; i < 3; ++i) {
    Mat<float> y = x.middleRows(i * 2, 2);
    p.action_normalizer().unnormalize(y);
    CHECK(y == chunks[static_cast<std::size_t>(i)]);
  }
  // one flow-matching step is x + (t_next - t) * v
  p.begin_sampling(obs, ws);
  Mat<float> v;
  p.denoise_velocity(x, p.timesteps()[0], v, ws);
  Mat<float> stepped = x;
  p.denoise_step(stepped, 0, gens, ws);
  CHECK((stepped - (x + static_cast<float>(p.timesteps()[1] - p.timesteps()[0]) * v)).norm() < 1e-5f * (1 + x.norm()));
  // misuse is refused
  CHECK_THROWS_WITH(p.denoise_step(x, p.inference_steps(), gens, ws), Catch::Contains("is not in [0, "));
  CHECK_THROWS_WITH(p.denoise_step(x, 0, {&h0, &h1}, ws), Catch::Contains("2 generators for 3 observations"));
  CHECK_THROWS_WITH(p.denoise_step(x, 0, {&h0, nullptr, &h2}, ws), Catch::Contains("generator 1 is null"));
  Mat<float> short_x(4, 2);
  CHECK_THROWS_AS(p.denoise_velocity(short_x, 0.5, v, ws), Error);
  CHECK_THROWS_WITH(p.act_batch({}, {}, ws), Catch::Contains("no observations"));
  std::vector<PolicySample<float>> replayed = obs;
  replayed[1].replay = true;
  CHECK_THROWS_WITH(p.begin_sampling(replayed, ws), Catch::Contains("marked as replay"));
  std::vector<PolicySample<float>> nan_state = obs;  // a NaN state made an all-NaN chunk
  nan_state[2].state[0] = std::nanf("");
  CHECK_THROWS_WITH(p.begin_sampling(nan_state, ws), Catch::Contains("observation 2 has a non-finite state"));
  {
    std::vector<double> t3(3, 0.5);
    Mat<float> e3 = Mat<float>::Zero(6, 2), tgt;
    CHECK_THROWS_WITH(p.forward(nan_state, t3, e3, v, tgt, ws), Catch::Contains("sample 2 has a non-finite state"));
  }
  {
    Mat<float> h;
    Mask valid;
    TransformerCache<float> tc;
    CHECK_THROWS_WITH(p.encode_prefix({obs[0].images, obs[1].images}, {&obs[0].text, nullptr}, h, valid, tc, ws, true),
                      Catch::Contains("text of sample 1 is null"));
  }
  PolicyWorkspace<float> fresh;
  CHECK_THROWS_WITH(p.denoise_velocity(x, 0.5, v, fresh), Catch::Contains("call begin_sampling"));
  std::vector<double> times(3, 0.5);
  Mat<float> eps = Mat<float>::Zero(6, 2), target;
  p.begin_sampling(obs, ws);
  p.forward(obs, times, eps, v, target, ws);  // a forward replaces the prepared sampling
  CHECK_THROWS_WITH(p.denoise_velocity(x, 0.5, v, ws), Catch::Contains("call begin_sampling"));
}
