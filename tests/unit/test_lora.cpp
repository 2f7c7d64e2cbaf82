// Tests of lvla/lora: single LoRA, dual-timescale LoRA with its gate and gradient routing,
// experts with a router, adapted layers switched by config, and adapter files.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "lvla/io/adapter_io.hpp"
#include "lvla/lora/lora.hpp"
#include "lvla/nn/block.hpp"
#include "lvla/optim/adamw.hpp"
#include "support/gradcheck.hpp"

using namespace lvla;
using lvla_test::grad_check;
using lvla_test::weighted_sum;

namespace {

constexpr double kGradTol = 1e-6;

template <class S>
double max_abs(const Mat<S>& m) {
  return m.size() ? static_cast<double>(m.cwiseAbs().maxCoeff()) : 0.0;
}
// max |a - b| / max(|b|, tiny)
template <class A, class B>
double rel_diff(const A& a, const B& b) {
  const double scale = std::max(static_cast<double>(b.cwiseAbs().maxCoeff()), 1e-300);
  return static_cast<double>((a - b).cwiseAbs().maxCoeff()) / scale;
}

/// One frozen linear with an AdapterSet of any kind, in one store with the backbone: the
/// smallest "model" every adapter test runs.
template <class S>
struct AdaptedLayer {
  ParamStore<S> store;
  Linear<S> lin;
  std::unique_ptr<AdapterSet<S>> set;
  Index in, out;
  Mat<S> context;   // (B, Dc)
  Mat<S> x;         // (B*T, in)
  Mat<S> wgt;       // (B*T, out) loss weights
  Mat<S> y, dx;
  LinearCache<S> cache;
  GemmWorkspace<S> ws;
  std::vector<unsigned char> replay;
  AdapterContext<S> ctx;
  AdapterSetCache<S> acache;  // the gate's (router's) per-batch values

  AdaptedLayer(const AdapterConfig& cfg, Index in_, Index out_, Index batch, Index tokens,
               std::uint64_t seed, bool bias = true, bool random_b = true)
      : in(in_), out(out_) {
    set = std::make_unique<AdapterSet<S>>(cfg);
    store.add_group("backbone", {0.0, 0.0, true});
    linear_register(store, "backbone", "layer", in, out, bias, lin);
    set->attach(lin, "layer", in, out);
    set->register_params(store);
    store.finalize();
    Rng rng(seed);
    linear_init(lin.w, rng);
    set->init(rng);
    if (random_b) randomize(rng);
    const Index dc = cfg.context_dim > 0 ? cfg.context_dim : 3;
    context.resize(batch, dc);
    rng.fill_normal(context);
    x.resize(batch * tokens, in);
    rng.fill_normal(x);
    wgt.resize(batch * tokens, out);
    rng.fill_normal(wgt);
    replay.assign(static_cast<std::size_t>(batch), 0);
    ctx.context = &context;
    ctx.tokens_per_sample = tokens;
    ctx.replay = nullptr;
  }

  /// Every adapter and gate tensor random (a fresh B = 0 and w_l = 0 would hide gradients).
  void randomize(Rng& rng) {
    for (const std::string& g : set->groups()) rng.fill_normal(store.group(g).value, 0.5);
  }

  double loss() {
    set->forward_begin(ctx, acache);
    ensure_shape(y, x.rows(), out);
    linear_forward(lin, x, y, cache, ctx, ws);
    return static_cast<double>(weighted_sum(y, wgt));
  }
  /// Zeroes all gradients, runs forward and backward of sum(wgt .* y) with dy = `dy`.
  void backward(const Mat<S>& dy) {
    store.zero_grad();
    loss();
    dx = Mat<S>::Zero(x.rows(), in);
    linear_backward(lin, x, dy, &dx, cache, ctx, ws);
    set->backward_end(acache);
  }
  void backward() { backward(wgt); }

  void check_group(const std::string& g) {
    auto& grp = store.group(g);
    const Vec<S> analytic = grp.grad;
    const lvla_test::GradCheckResult r =
        grad_check(grp.value.data(), analytic.data(), grp.size(), [&] { return loss(); });
    INFO(r.describe(g));
    CHECK(r.max_rel_error <= kGradTol);
  }
  void check_input() {
    const Mat<S> analytic = dx;
    const lvla_test::GradCheckResult r =
        grad_check(x.data(), analytic.data(), x.size(), [&] { return loss(); });
    INFO(r.describe("x"));
    CHECK(r.max_rel_error <= kGradTol);
  }
};

AdapterConfig lora_config(AdapterKind kind, Index rank, Index dc = 5) {
  AdapterConfig c;
  c.kind = kind;
  c.lora.rank = rank;
  c.lora.alpha = 2.0 * static_cast<double>(rank);
  c.context_dim = dc;
  c.gate_projection_dim = 4;
  c.max_experts = 3;
  return c;
}

/// y of the frozen linear alone.
template <class S>
Mat<S> frozen_output(const Linear<S>& lin, const Mat<S>& x) {
  Mat<S> y(x.rows(), lin.out());
  GemmWorkspace<S> ws;
  linear_forward(lin.w, x, y, ws);
  return y;
}

}  // namespace

// ---- single LoRA ------------------------------------------------------------------------------

TEST_CASE("lora: a fresh adapter (B = 0) leaves the frozen layer's output unchanged", "[lora]") {
  for (AdapterKind kind : {AdapterKind::Lora, AdapterKind::DualLora, AdapterKind::Experts}) {
    AdaptedLayer<double> m(lora_config(kind, 3), 7, 6, 2, 4, 11, true, /*random_b=*/false);
    m.loss();
    const Mat<double> base = frozen_output(m.lin, m.x);
    INFO(adapter_kind_name(kind));
    CHECK(m.y == base);
    // ...and the test is not vacuous: a non-zero B changes it.
    Rng rng(5);
    m.randomize(rng);
    m.loss();
    CHECK(max_abs<double>(m.y - base) > 1e-3);
  }
}

TEST_CASE("lora: PEFT initialisation (kaiming-uniform or gaussian A, zero B)", "[lora]") {
  const Index in = 400, out = 300, r = 8;
  for (LoraInit init : {LoraInit::KaimingUniform, LoraInit::Gaussian}) {
    ParamStore<double> store;
    store.add_group("lora");
    LoraConfig cfg;
    cfg.rank = r;
    cfg.init = init;
    LoraAdapter<double> ad(in, out, cfg);
    ad.register_params(store, "lora", "m");
    store.finalize();
    Rng rng(3);
    ad.init(rng);
    const Mat<double> a = ad.params().a;
    CHECK(ad.params().b.cwiseAbs().maxCoeff() == 0.0);
    const double mean = a.mean();
    const double sd = std::sqrt((a.array() - mean).square().mean());
    if (init == LoraInit::KaimingUniform) {
      const double bound = 1.0 / std::sqrt(double(in));
      CHECK(a.cwiseAbs().maxCoeff() <= bound);
      CHECK(sd == Approx(bound / std::sqrt(3.0)).epsilon(0.03));  // U(-b, b) has sd b/sqrt(3)
    } else {
      CHECK(sd == Approx(1.0 / r).epsilon(0.03));
    }
    CHECK(std::abs(mean) < 0.05 * sd);
  }
}

TEST_CASE("lora: unmerged forward equals the materialised weight, plain and rsLoRA", "[lora]") {
  for (bool rs : {false, true}) {
    AdapterConfig cfg = lora_config(AdapterKind::Lora, 4);
    cfg.lora.rslora = rs;
    AdaptedLayer<double> m(cfg, 9, 7, 1, 5, 21);
    m.loss();
    LoraAdapter<double>& ad = *m.set->layer(0).lora();
    const double g = rs ? cfg.lora.alpha / 2.0 : cfg.lora.alpha / 4.0;
    CHECK(ad.scale() == Approx(g));
    const Mat<double> w = Mat<double>(m.lin.w.weight) + lora_delta_ref(ad.params(), ad.scale());
    Mat<double> ref = m.x * w.transpose();
    ref.rowwise() += m.lin.w.bias.transpose();
    CHECK(rel_diff(m.y, ref) < 1e-13);
  }
}

TEST_CASE("lora: merged equals unmerged, and unmerge restores W0 bit for bit", "[lora]") {
  AdaptedLayer<double> m(lora_config(AdapterKind::Lora, 3), 8, 6, 2, 3, 31);
  m.loss();
  const Mat<double> unmerged = m.y;
  const Mat<double> w0 = m.lin.w.weight;
  m.set->merge_all();
  CHECK(m.set->layer(0).merged());
  CHECK(max_abs<double>(Mat<double>(m.lin.w.weight) - w0) > 1e-3);  // the weight did change
  m.loss();  // the adapter adds nothing while merged
  CHECK(rel_diff(m.y, unmerged) < 1e-13);
  Mat<double> dy = m.wgt;
  CHECK_THROWS_AS(m.backward(dy), Error);  // no training on a merged adapter
  m.set->unmerge_all();
  CHECK(Mat<double>(m.lin.w.weight) == w0);
  m.loss();
  CHECK(m.y == unmerged);
}

TEST_CASE("lora: gradients of A, B and x match central differences; W0 gets none", "[lora][grad]") {
  for (bool rs : {false, true}) {
    AdapterConfig cfg = lora_config(AdapterKind::Lora, 3);
    cfg.lora.rslora = rs;
    AdaptedLayer<double> m(cfg, 6, 5, 2, 3, 41);
    m.backward();
    m.check_group(AdapterGroups::lora);
    m.check_input();
    CHECK(m.store.group("backbone").grad.cwiseAbs().maxCoeff() == 0.0);
    CHECK(m.lin.trainable == false);
    CHECK(m.store.group(AdapterGroups::lora).grad.cwiseAbs().maxCoeff() > 0.0);
  }
}

// ---- dual-timescale LoRA ----------------------------------------------------------------------

TEST_CASE("lora: fused dual pass equals per-sample materialised weights", "[lora]") {
  AdaptedLayer<double> m(lora_config(AdapterKind::DualLora, 4), 10, 8, 3, 5, 51);
  m.loss();
  const DualLoraAdapter<double>& ad = *m.set->layer(0).dual();
  const Vec<double> alpha = m.acache.gate.out.values.col(0);
  REQUIRE(std::abs(alpha(0) - alpha(1)) > 1e-3);  // samples really get different alphas
  Mat<double> ref(m.x.rows(), m.out);
  dual_lora_forward_ref(m.lin.w, ad, m.x, alpha, ref);
  CHECK(rel_diff(m.y, ref) < 1e-13);
}

TEST_CASE("lora: alpha -> 0 and alpha -> 1 reduce to the short- or long-term pathway alone", "[lora]") {
  for (double bias : {-40.0, 40.0}) {
    AdaptedLayer<double> m(lora_config(AdapterKind::DualLora, 3), 7, 6, 2, 4, 61);
    GateBank<double>& gate = *m.set->gate();
    gate.params().weight.setZero();
    gate.params().bias.setConstant(bias);
    m.loss();
    DualLoraAdapter<double>& ad = *m.set->layer(0).dual();
    const LoraParams<double>& only = bias < 0 ? ad.short_term() : ad.long_term();
    Mat<double> ref = frozen_output(m.lin, m.x);
    Mat<double> u;
    GemmWorkspace<double> ws;
    lora_forward(only, ad.scale(), m.x, ref, u, ws);
    INFO("gate bias " << bias);
    CHECK(rel_diff(m.y, ref) < 1e-12);
    // the other pathway does matter at alpha = 0.5
    gate.params().bias.setZero();
    m.loss();
    CHECK(rel_diff(m.y, ref) > 1e-3);
  }
}

TEST_CASE("lora: a fresh gate gives the documented initial alpha for every sample", "[lora]") {
  for (double a0 : {0.5, 0.2}) {
    AdapterConfig cfg = lora_config(AdapterKind::DualLora, 2);
    cfg.initial_alpha = a0;
    AdaptedLayer<double> m(cfg, 5, 5, 4, 2, 71, true, /*random_b=*/false);
    m.set->forward_begin(m.ctx, m.acache);
    const Mat<double>& alpha = m.acache.gate.out.values;
    CHECK(alpha.rows() == 4);
    CHECK((alpha.array() - a0).abs().maxCoeff() < 1e-15);
  }
}

TEST_CASE("lora: dual LoRA and gate gradients match central differences", "[lora][grad]") {
  // Without a replay mask every pathway learns from every sample, so each group's gradient is
  // the full derivative of the loss, including the path through alpha into the gate.
  AdaptedLayer<double> m(lora_config(AdapterKind::DualLora, 3, 4), 6, 5, 3, 2, 81);
  m.backward();
  for (const char* g : {AdapterGroups::short_term, AdapterGroups::long_term, AdapterGroups::gate})
    m.check_group(g);
  m.check_input();
  CHECK(m.store.group(AdapterGroups::gate).grad.cwiseAbs().minCoeff() > 0.0);
  CHECK(m.store.group("backbone").grad.cwiseAbs().maxCoeff() == 0.0);
}

TEST_CASE("lora: the gate standardises its context before phi (center, per-sample RMS, spread)", "[lora][grad]") {
  AdaptedLayer<double> m(lora_config(AdapterKind::DualLora, 3, 4), 6, 5, 4, 2, 83);
  GateBank<double>& gate = *m.set->gate();
  const Index dc = m.context.cols();
  // one shared direction dominates the contexts: they are nearly parallel
  Mat<double> c = m.context;
  c.rowwise() += Vec<double>::Constant(dc, 9.0).transpose();
  gate.fit_context_normalization(c);
  REQUIRE(gate.context_normalized());
  const Vec<double> mean = c.colwise().mean().transpose();
  const double spread = std::sqrt((c.rowwise() - mean.transpose()).squaredNorm() / static_cast<double>(c.size()));
  CHECK((gate.context_center() - mean).norm() < 1e-12);
  CHECK(std::abs(gate.context_spread() - spread) < 1e-12);
  // slow reference of c~, one sample and one feature at a time
  Mat<double> far = c;
  far.row(0) += Vec<double>::Constant(dc, 100.0).transpose();  // a context far from the center
  Mat<double> z;
  gate.standardize_context(far, z);
  for (Index b = 0; b < far.rows(); ++b) {
    double ms = 0;
    for (Index j = 0; j < dc; ++j) ms += (far(b, j) - mean(j)) * (far(b, j) - mean(j)) / static_cast<double>(dc);
    double rms = 0;
    for (Index j = 0; j < dc; ++j) {
      CHECK(std::abs(z(b, j) - (far(b, j) - mean(j)) / std::sqrt(ms + spread * spread)) < 1e-12);
      rms += z(b, j) * z(b, j) / static_cast<double>(dc);
    }
    CHECK(std::sqrt(rms) < 1.0);
  }
  CHECK(std::sqrt(z.row(0).squaredNorm() / static_cast<double>(dc)) > 0.99);  // far: unit RMS, not 100
  const Mat<double> a_fit = gate.alpha(far);
  gate.clear_context_normalization();
  CHECK_FALSE(gate.context_normalized());
  Mat<double> same;
  gate.standardize_context(far, same);
  CHECK(same == far);
  CHECK((gate.alpha(z) - a_fit).cwiseAbs().maxCoeff() < 1e-14);
  // gradients still match central differences through the standardised context
  m.context = c;
  gate.fit_context_normalization(c);
  m.backward();
  m.check_group(AdapterGroups::gate);
  // bad input
  REQUIRE_THROWS_AS(gate.set_context_normalization(Vec<double>::Zero(2), 1.0), Error);
  REQUIRE_THROWS_AS(gate.set_context_normalization(mean, 0.0), Error);
  REQUIRE_THROWS_AS(gate.set_context_normalization(mean, std::nan("")), Error);
  REQUIRE_THROWS_AS(gate.fit_context_normalization(Mat<double>(0, dc)), Error);
  REQUIRE_THROWS_AS(gate.fit_context_normalization(Mat<double>::Zero(3, dc + 1)), Error);
}

TEST_CASE("lora: a gate trained on nearly parallel contexts separates them only when standardised", "[lora]") {
  // Pooled prefix features of one robot scene share a large common part; what tells tasks apart
  // is a small offset. Train the gate alone (AdamW at the learner's gate rate), as a stream does:
  // first every sample wants the same alpha (alpha -> 0.9: one task, no replay yet), then class 0
  // alpha -> 0 and class 1 alpha -> 1 (cross-entropy on alpha); look at what it learned.
  const Index dc = 64, n = 32;
  Rng rng(3);
  Vec<double> common(dc), offset(dc);
  rng.fill_normal(common);
  common *= 2.0;  // |common| ~ 16, as the xArm contexts' shared part (|mean| ~ 9, RMS 0.85 per feature)
  rng.fill_normal(offset);
  offset *= 0.25;
  Mat<double> c(n, dc);
  rng.fill_normal(c);
  c *= 0.1;
  for (Index i = 0; i < n; ++i) c.row(i) += (common + (i % 2 ? 1.0 : -1.0) * offset).transpose();
  auto train = [&](bool standardise) {
    ParamStore<double> store;
    store.add_group("gate", {1e-2, 0.0, false});
    GateBank<double> gate(GateConfig{dc, 16, 2, 0.5});
    gate.register_params(store, "gate");
    store.finalize();
    Rng init(4);
    gate.init(init);
    if (standardise) gate.fit_context_normalization(c.topRows(n / 2));  // fitted on part of the data
    AdamW<double> opt(store);
    GateCache<double> gc;
    for (int step = 0; step < 700; ++step) {
      store.zero_grad();
      gate.forward(c, gc);
      const Mat<double>& a = gc.out.values;
      for (Index i = 0; i < n; ++i)
        for (Index l = 0; l < 2; ++l) {  // d/dalpha of -[y log a + (1 - y) log(1 - a)]
          const double y = step < 300 ? 0.9 : (i % 2 ? 1.0 : 0.0);
          gc.out.grad(i, l) = (a(i, l) - y) / (a(i, l) * (1.0 - a(i, l))) / n;
        }
      gate.backward(gc);
      opt.step(store);
    }
    const Mat<double> alpha = gate.alpha(c);
    double a0 = 0, a1 = 0;
    for (Index i = 0; i < n; ++i) (i % 2 ? a1 : a0) += alpha.row(i).mean() / (n / 2);
    return std::make_pair(a0, a1);
  };
  const auto raw = train(false), std_ = train(true);
  std::printf("gate on nearly parallel contexts, mean alpha class 0 / class 1: raw %.3f / %.3f, "
              "standardised %.3f / %.3f\n", raw.first, raw.second, std_.first, std_.second);
  CHECK(std_.first < 0.1);
  CHECK(std_.second > 0.9);
  // the defect the standardisation removes: on raw contexts the first phase grows the projection
  // along the shared direction until tanh saturates, and the gate can no longer tell them apart
  CHECK(std::abs(raw.second - raw.first) < 0.2);
}

TEST_CASE("lora: the gate sees a detached context (no gradient, context untouched)", "[lora][grad]") {
  AdaptedLayer<double> m(lora_config(AdapterKind::DualLora, 2, 3), 5, 4, 2, 3, 85);
  const Mat<double> c0 = m.context;
  m.backward();
  CHECK(m.context == c0);
  // The loss does depend on c through alpha, so a gradient to c would be non-zero if one were
  // produced; the store holds no tensor for it and the only trainable groups are the adapters'.
  const double l0 = m.loss();
  m.context(0, 0) += 0.5;
  CHECK(std::abs(m.loss() - l0) > 1e-6);
  m.context = c0;
  for (const auto& g : m.store.groups())
    if (g.name == "backbone") CHECK(g.grad.cwiseAbs().maxCoeff() == 0.0);
  CHECK(m.store.find("context") == nullptr);
}

TEST_CASE("lora: one routed backward over a mixed batch equals separate backwards per loss term",
          "[lora][grad]") {
  const Index batch = 5, tokens = 3;
  AdaptedLayer<double> m(lora_config(AdapterKind::DualLora, 3, 4), 6, 5, batch, tokens, 91);
  m.replay = {0, 1, 1, 0, 1};  // current, replay, replay, current, replay
  const Index n = batch * tokens;
  Mat<double> cur_w = m.wgt, rep_w = m.wgt;  // L_new and L_rep weights
  for (Index b = 0; b < batch; ++b) (m.replay[b] ? cur_w : rep_w).middleRows(b * tokens, tokens).setZero();
  REQUIRE(cur_w.rows() == n);

  // one backward of L_new + L_rep with the mask
  m.ctx.replay = &m.replay;
  m.backward(m.wgt);
  const Vec<double> sh = m.store.group(AdapterGroups::short_term).grad;
  const Vec<double> lg = m.store.group(AdapterGroups::long_term).grad;
  const Vec<double> gt = m.store.group(AdapterGroups::gate).grad;
  const Mat<double> dx = m.dx;

  // separate unrouted backwards of each term alone
  m.ctx.replay = nullptr;
  m.backward(cur_w);
  const Vec<double> sh_new = m.store.group(AdapterGroups::short_term).grad;
  const Vec<double> gt_new = m.store.group(AdapterGroups::gate).grad;
  const Mat<double> dx_new = m.dx;
  m.backward(rep_w);
  const Vec<double> lg_rep = m.store.group(AdapterGroups::long_term).grad;
  const Vec<double> gt_rep = m.store.group(AdapterGroups::gate).grad;
  const Mat<double> dx_rep = m.dx;

  CHECK(rel_diff(sh, sh_new) < 1e-13);
  CHECK(rel_diff(lg, lg_rep) < 1e-13);
  CHECK(rel_diff(gt, Vec<double>(gt_new + gt_rep)) < 1e-13);
  CHECK(rel_diff(dx, Mat<double>(dx_new + dx_rep)) < 1e-13);
  // the routing is not vacuous: the full loss has other gradients
  m.backward(m.wgt);
  CHECK(rel_diff(Vec<double>(m.store.group(AdapterGroups::short_term).grad), sh_new) > 1e-3);

  // ...and each routed gradient is the central difference of its own loss term
  m.ctx.replay = &m.replay;
  m.backward(m.wgt);
  for (const auto& term : {std::make_pair(AdapterGroups::short_term, &cur_w),
                           std::make_pair(AdapterGroups::long_term, &rep_w)}) {
    auto& grp = m.store.group(term.first);
    const Vec<double> analytic = grp.grad;
    const Mat<double>& w = *term.second;
    const auto r = grad_check(grp.value.data(), analytic.data(), grp.size(), [&] {
      m.loss();
      return weighted_sum(m.y, w);
    });
    INFO(r.describe(term.first));
    CHECK(r.max_rel_error <= kGradTol);
  }
}

TEST_CASE("lora: the memory path (B * Tm rows) uses the same per-sample alpha", "[lora]") {
  AdaptedLayer<double> m(lora_config(AdapterKind::DualLora, 2), 6, 6, 2, 3, 95);
  m.set->forward_begin(m.ctx, m.acache);
  Mat<double> mem(2 * 5, 6);  // Tm = 5 rows per sample although tokens_per_sample is 3
  Rng rng(1);
  rng.fill_normal(mem);
  Mat<double> y(mem.rows(), 6), ref(mem.rows(), 6);
  LinearCache<double> cache;
  linear_forward(m.lin, mem, y, cache, m.ctx, m.ws);
  dual_lora_forward_ref(m.lin.w, *m.set->layer(0).dual(), mem,
                        Vec<double>(m.acache.gate.out.values.col(0)), ref);
  CHECK(rel_diff(y, ref) < 1e-13);
}

TEST_CASE("lora: float agrees with double within 1e-4", "[lora]") {
  AdapterConfig cfg = lora_config(AdapterKind::DualLora, 4, 6);
  AdaptedLayer<double> d(cfg, 16, 12, 3, 4, 101);
  AdaptedLayer<float> f(cfg, 16, 12, 3, 4, 101);
  REQUIRE(d.store.groups().size() == f.store.groups().size());
  for (std::size_t g = 0; g < d.store.groups().size(); ++g)
    f.store.groups()[g].value = d.store.groups()[g].value.cast<float>();
  f.context = d.context.cast<float>();
  f.x = d.x.cast<float>();
  f.wgt = d.wgt.cast<float>();
  d.replay = f.replay = {1, 0, 1};
  d.ctx.replay = &d.replay;
  f.ctx.replay = &f.replay;
  d.backward();
  f.backward();
  CHECK(rel_diff(Mat<double>(f.y.cast<double>()), d.y) < 1e-4);
  CHECK(rel_diff(Mat<double>(f.dx.cast<double>()), d.dx) < 1e-4);
  for (std::size_t g = 0; g < d.store.groups().size(); ++g) {
    if (d.store.groups()[g].name == "backbone") continue;
    INFO(d.store.groups()[g].name);
    CHECK(rel_diff(Vec<double>(f.store.groups()[g].grad.cast<double>()), d.store.groups()[g].grad) < 1e-4);
  }
}

// ---- experts --------------------------------------------------------------------------------

TEST_CASE("lora: experts, router and shared adapter gradients; older experts stay frozen",
          "[lora][grad]") {
  AdaptedLayer<double> m(lora_config(AdapterKind::Experts, 2, 4), 6, 5, 3, 2, 111);
  m.set->activate_next_expert(m.store);  // expert 0 frozen, expert 1 learns
  CHECK(m.set->router()->active() == 2);
  CHECK(m.store.group("experts.0").options.frozen);
  CHECK(!m.store.group("experts.1").options.frozen);
  CHECK(m.store.group("experts.2").options.frozen);  // not active yet
  m.backward();
  m.check_group(AdapterGroups::experts);  // router + shared adapter
  m.check_group("experts.1");
  m.check_input();
  CHECK(m.store.group("experts.0").grad.cwiseAbs().maxCoeff() == 0.0);
  CHECK(m.store.group("experts.2").grad.cwiseAbs().maxCoeff() == 0.0);
  CHECK(m.store.group("experts.1").grad.cwiseAbs().maxCoeff() > 0.0);
  // expert 0 still takes part in the forward pass (its output changes y)
  const double l0 = m.loss();
  m.store.group("experts.0").value *= 2.0;
  CHECK(std::abs(m.loss() - l0) > 1e-6);
  // the router's weights are a softmax over the active experts
  const Mat<double>& pi = m.acache.router.out.values;
  CHECK((pi.leftCols(2).rowwise().sum().array() - 1.0).abs().maxCoeff() < 1e-14);
  CHECK(pi.col(2).cwiseAbs().maxCoeff() == 0.0);
}

TEST_CASE("lora: forward and backward of every adapter kind allocate nothing once warmed up",
          "[lora]") {
  for (AdapterKind kind : {AdapterKind::Lora, AdapterKind::DualLora, AdapterKind::Experts}) {
    INFO(adapter_kind_name(kind));
    AdaptedLayer<float> m(lora_config(kind, 4, 6), 32, 24, 3, 5, 171);
    m.replay = {0, 1, 0};
    m.ctx.replay = &m.replay;
    m.backward();  // warm up every buffer
    Eigen::internal::set_is_malloc_allowed(false);
    bool allocated = false;
    try {
      m.backward();
    } catch (const lvla_test::EigenAssertion&) {
      allocated = true;
    }
    Eigen::internal::set_is_malloc_allowed(true);
    CHECK_FALSE(allocated);
  }
}

// ---- adapted layers in a transformer block ----------------------------------------------------

TEST_CASE("lora: one block switches adapter kind by config; counts per group; W0 frozen", "[lora]") {
  BlockConfig bc;
  bc.dim = 8;
  bc.heads = 2;
  bc.mlp_hidden = 12;
  const Index batch = 2, tokens = 3, dc = 5, r = 2;
  for (AdapterKind kind : {AdapterKind::None, AdapterKind::Lora, AdapterKind::DualLora, AdapterKind::Experts}) {
    INFO(adapter_kind_name(kind));
    ParamStore<double> store;
    store.add_group("backbone", {0.0, 0.0, true});
    BlockParams<double> bp;
    block_register(store, "backbone", "blk", bc, bp);
    block_set_trainable(bp, false);
    AdapterSet<double> set(lora_config(kind, r, dc));
    struct Named { Linear<double>* l; const char* n; Index in, out; };
    const std::vector<Named> lins = {{&bp.attn.q, "blk.attn.q", 8, 8}, {&bp.attn.k, "blk.attn.k", 8, 8},
                                     {&bp.attn.v, "blk.attn.v", 8, 8}, {&bp.attn.o, "blk.attn.o", 8, 8},
                                     {&bp.mlp.up, "blk.mlp.up", 8, 12}, {&bp.mlp.gate, "blk.mlp.gate", 8, 12},
                                     {&bp.mlp.down, "blk.mlp.down", 12, 8}};
    for (const Named& l : lins) set.attach(*l.l, l.n, l.in, l.out);
    set.register_params(store);
    store.finalize();
    Rng rng(7);
    block_init(bc, bp, rng);
    set.init(rng);

    Index lora_size = 0;
    for (const Named& l : lins) lora_size += r * (l.in + l.out);
    const AdapterParamCounts c = set.param_counts(store);
    switch (kind) {
      case AdapterKind::None: CHECK(c.total() == 0); break;
      case AdapterKind::Lora: CHECK(c.lora == lora_size); CHECK(c.total() == lora_size); break;
      case AdapterKind::DualLora:
        CHECK(c.short_term == lora_size);
        CHECK(c.long_term == lora_size);
        CHECK(c.gate == 4 * dc + 4 + 7 * 4 + 7);  // W_phi, b_phi, w_l, b_l
        CHECK(store.group(AdapterGroups::long_term).options.lr <
              store.group(AdapterGroups::short_term).options.lr);
        break;
      case AdapterKind::Experts:
        CHECK(c.experts == 4 * lora_size + 3 * dc + 3);  // 3 experts + shared + router
        CHECK(c.experts_trainable == 2 * lora_size + 3 * dc + 3);
        break;
      case AdapterKind::Custom:
        FAIL("the built-in kinds only (a custom kind needs its CustomAdapterKind)");
        break;
    }
    CHECK(store.count_trainable() == c.experts_trainable + c.lora + c.short_term + c.long_term + c.gate);

    Mat<double> context(batch, dc), x(batch * tokens, 8), y(batch * tokens, 8), y0(batch * tokens, 8);
    rng.fill_normal(context);
    rng.fill_normal(x);
    std::vector<unsigned char> replay = {0, 1};
    AdapterContext<double> ctx{&context, tokens, &replay};
    AdapterContext<double> none{};
    BlockCache<double> cache, cache0;
    GemmWorkspace<double> ws;
    AdapterSetCache<double> acache;
    set.forward_begin(ctx, acache);
    block_forward(bc, bp, x, batch, nullptr, nullptr, nullptr, y, cache, ctx, ws);
    // a fresh adapter of any kind is a no-op on the whole block
    for (const Named& l : lins) l.l->adapter = nullptr;
    block_forward(bc, bp, x, batch, nullptr, nullptr, nullptr, y0, cache0, none, ws);
    CHECK(rel_diff(y, y0) < 1e-14);
    for (Index i = 0; i < set.size(); ++i) {
      AdaptedLinear<double>& al = set.layer(i);
      // re-attach: the hook is the AdaptedLinear's adapter
      if (al.lora()) al.base().adapter = al.lora();
      if (al.dual()) al.base().adapter = al.dual();
      if (al.experts()) al.base().adapter = al.experts();
    }
    if (kind == AdapterKind::None) continue;
    for (const std::string& g : set.groups()) rng.fill_normal(store.group(g).value, 0.3);
    store.zero_grad();
    set.forward_begin(ctx, acache);
    block_forward(bc, bp, x, batch, nullptr, nullptr, nullptr, y, cache, ctx, ws);
    CHECK(rel_diff(y, y0) > 1e-3);
    Mat<double> dx = Mat<double>::Zero(x.rows(), 8), dy = Mat<double>::Ones(x.rows(), 8);
    block_backward(bc, bp, x, cache, nullptr, dy, dx, ctx, ws);
    set.backward_end(acache);
    CHECK(store.group("backbone").grad.cwiseAbs().maxCoeff() == 0.0);
    double adapter_grad = 0.0;
    for (const std::string& g : set.groups()) adapter_grad += store.group(g).grad.cwiseAbs().sum();
    CHECK(adapter_grad > 0.0);
  }
}

// ---- bad input --------------------------------------------------------------------------------

TEST_CASE("lora: invalid ranks, contexts, masks and configs throw lvla::Error", "[lora][bad-input]") {
  LoraConfig c;
  c.rank = 0;
  CHECK_THROWS_AS(LoraAdapter<double>(8, 6, c), Error);
  c.rank = 7;  // > min(8, 6)
  CHECK_THROWS_WITH(LoraAdapter<double>(8, 6, c), Catch::Contains("min(in, out) = 6") && Catch::Contains("7"));
  c.rank = 6;
  CHECK_NOTHROW(LoraAdapter<double>(8, 6, c));
  c.rank = 9;
  CHECK_THROWS_AS(DualLoraAdapter<double>(8, 9, c, 1, 0), Error);
  c.rank = 2;
  CHECK_THROWS_AS(DualLoraAdapter<double>(8, 9, c, 1, 1), Error);  // layer out of range
  CHECK_THROWS_AS(DualLoraAdapter<double>(8, 9, c, 0, 0), Error);  // a gate without layers
  CHECK_THROWS_AS(GateBank<double>(GateConfig{4, 3, 1, 1.0}), Error);  // initial alpha not in (0, 1)
  CHECK_THROWS_AS(GateBank<double>(GateConfig{0, 3, 1, 0.5}), Error);

  {  // rank checks through the config-driven path
    AdapterSet<double> set(lora_config(AdapterKind::Lora, 5));
    Linear<double> lin;
    CHECK_THROWS_AS(set.attach(lin, "m", 8, 4), Error);
  }
  {  // a gate override on adapters without a gate would be silently ignored; a layer out of range
    AdaptedLayer<double> m(lora_config(AdapterKind::Lora, 2), 6, 5, 2, 3, 122);
    m.acache.gate_override = 1.0;
    CHECK_THROWS_WITH(m.set->forward_begin(m.ctx, m.acache), Catch::Contains("adapters are 'lora'"));
    m.acache.gate_override = std::nan("");
    m.acache.alpha_rows = {0.0, 1.0};
    CHECK_THROWS_WITH(m.set->forward_begin(m.ctx, m.acache), Catch::Contains("alpha_rows"));
    m.acache.alpha_rows.clear();
    m.set->forward_begin(m.ctx, m.acache);
    CHECK_THROWS_WITH(m.set->layer(1), Catch::Contains("index 1 is outside [0, 1)"));
    CHECK_THROWS_AS(m.set->layer(-1), Error);
  }
  {  // eta_lg must be below eta_sh
    AdapterConfig cfg = lora_config(AdapterKind::DualLora, 2);
    cfg.rates.long_term = cfg.rates.short_term;
    CHECK_THROWS_WITH(AdapterSet<double>(cfg), Catch::Contains("eta_lg"));
  }
  {  // context of the wrong width, x not made of whole samples, bad replay masks
    AdaptedLayer<double> m(lora_config(AdapterKind::DualLora, 2, 5), 6, 5, 2, 3, 121);
    Mat<double> wrong(2, 4);
    wrong.setOnes();
    AdapterContext<double> bad = m.ctx;
    bad.context = &wrong;
    CHECK_THROWS_WITH(m.set->forward_begin(bad, m.acache), Catch::Contains("expected 5 columns, got 4"));
    CHECK_THROWS_AS(m.set->gate()->alpha(wrong), Error);
    m.set->forward_begin(m.ctx, m.acache);
    Mat<double> x7(7, 6), y7(7, 5);
    x7.setOnes();
    LinearCache<double> cache;
    CHECK_THROWS_WITH(linear_forward(m.lin, x7, y7, cache, m.ctx, m.ws), Catch::Contains("multiple"));
    std::vector<unsigned char> short_mask = {0};
    m.ctx.replay = &short_mask;
    CHECK_THROWS_WITH(m.loss(), Catch::Contains("replay mask"));
    std::vector<unsigned char> bad_mask = {0, 2};
    m.ctx.replay = &bad_mask;
    CHECK_THROWS_AS(m.loss(), Error);
    m.ctx.replay = nullptr;
    AdapterContext<double> no_ctx;
    CHECK_THROWS_AS(m.set->forward_begin(no_ctx, m.acache), Error);
    CHECK_THROWS_AS(m.set->layer(0).merge(), Error);  // a gated update has no single weight
    Mat<double> x_wrong(6, 4);
    x_wrong.setOnes();
    Mat<double> y6(6, 5);
    CHECK_THROWS_AS(linear_forward(m.lin, x_wrong, y6, cache, m.ctx, m.ws), Error);
  }
  CHECK_THROWS_AS(adapter_kind_from_name("lorax"), Error);
}

// ---- files ------------------------------------------------------------------------------------

namespace {
std::string temp_path(const std::string& name) {
  return "/tmp/lvla_test_lora_" + std::to_string(::getpid()) + "_" + name + ".safetensors";
}
}  // namespace

TEST_CASE("lora: a single-LoRA file has PEFT's names and shapes and round-trips", "[lora][io]") {
  const std::string path = temp_path("single");
  AdaptedLayer<double> a(lora_config(AdapterKind::Lora, 3), 8, 6, 1, 2, 131);
  save_adapters(path, *a.set, a.store, Dtype::F32);
  const SafetensorsContents file = safetensors_load(path);
  REQUIRE(file.tensors.size() == 2);
  const NamedTensor* ta = file.find("layer.lora_A.weight");
  const NamedTensor* tb = file.find("layer.lora_B.weight");
  REQUIRE(ta != nullptr);
  REQUIRE(tb != nullptr);
  CHECK(ta->shape == std::vector<std::uint64_t>{3, 8});  // (r, in)
  CHECK(tb->shape == std::vector<std::uint64_t>{6, 3});  // (out, r)
  CHECK(ta->dtype == Dtype::F32);
  CHECK(file.metadata.at("format") == "pt");
  CHECK(file.metadata.at("lvla.adapter_kind") == "lora");

  AdaptedLayer<double> b(lora_config(AdapterKind::Lora, 3), 8, 6, 1, 2, 999);
  b.x = a.x;
  const LoadParamsReport rep = load_adapters(path, *b.set, b.store);
  CHECK(rep.loaded.size() == 2);
  const Vec<double> expect = a.store.group("lora").value.cast<float>().cast<double>();
  CHECK(b.store.group("lora").value == expect);
  std::remove(path.c_str());
}

TEST_CASE("lora: dual and expert files round-trip with their long-term, gate and router tensors",
          "[lora][io]") {
  for (AdapterKind kind : {AdapterKind::DualLora, AdapterKind::Experts}) {
    INFO(adapter_kind_name(kind));
    const std::string path = temp_path(adapter_kind_name(kind));
    AdaptedLayer<double> a(lora_config(kind, 2), 7, 5, 2, 2, 141);
    if (kind == AdapterKind::Experts) a.set->activate_next_expert(a.store);
    const double la = a.loss();
    save_adapters(path, *a.set, a.store);
    const SafetensorsContents file = safetensors_load(path);
    if (kind == AdapterKind::DualLora) {
      for (const char* n : {"layer.lora_A_short.weight", "layer.lora_B_short.weight",
                            "layer.lora_A_long.weight", "layer.lora_B_long.weight", "lora_gate.phi.weight",
                            "lora_gate.phi.bias", "lora_gate.weight", "lora_gate.bias"})
        CHECK(file.find(n) != nullptr);
      CHECK(file.find("layer.lora_B_long.weight")->shape == std::vector<std::uint64_t>{5, 2});
    } else {
      for (const char* n : {"layer.experts.0.lora_A.weight", "layer.experts.2.lora_B.weight",
                            "layer.shared.lora_A.weight", "lora_router.weight", "lora_router.bias"})
        CHECK(file.find(n) != nullptr);
    }
    CHECK(file.find("layer.weight") == nullptr);  // no backbone weights
    AdaptedLayer<double> b(lora_config(kind, 2), 7, 5, 2, 2, 142);
    b.x = a.x;
    b.wgt = a.wgt;
    b.context = a.context;
    b.store.group("backbone").value = a.store.group("backbone").value;
    CHECK(std::abs(b.loss() - la) > 1e-6);
    load_adapters(path, *b.set, b.store);
    CHECK(b.loss() == Approx(la).epsilon(1e-14));
    if (kind == AdapterKind::Experts) CHECK(b.set->router()->active() == 2);
    std::remove(path.c_str());
  }
}

TEST_CASE("lora: a dual-LoRA file keeps the gate's context standardisation", "[lora][io]") {
  // the learner standardises the gate's context on the first task; an adapter file without it
  // made the loaded gate read raw contexts, so the loaded model's alphas and actions differed
  const std::string path = temp_path("dual_ctx");
  AdaptedLayer<double> a(lora_config(AdapterKind::DualLora, 2), 7, 5, 2, 2, 143);
  Vec<double> center(a.set->gate()->config().context_dim);
  Rng rng(4);
  rng.fill_normal(center);
  a.set->gate()->set_context_normalization(center, 1.7);
  const double la = a.loss();
  save_adapters(path, *a.set, a.store);
  CHECK(safetensors_load(path).metadata.count("lvla.gate_context") == 1);
  AdaptedLayer<double> b(lora_config(AdapterKind::DualLora, 2), 7, 5, 2, 2, 144);
  b.x = a.x;
  b.wgt = a.wgt;
  b.context = a.context;
  b.store.group("backbone").value = a.store.group("backbone").value;
  load_adapters(path, *b.set, b.store);
  REQUIRE(b.set->gate()->context_normalized());
  CHECK(b.set->gate()->context_center() == center);
  CHECK(b.set->gate()->context_spread() == 1.7);
  CHECK(b.loss() == Approx(la).epsilon(1e-14));
  // a file without it (older, or never fitted) loads as a gate on raw contexts
  a.set->gate()->clear_context_normalization();
  save_adapters(path, *a.set, a.store);
  CHECK(safetensors_load(path).metadata.count("lvla.gate_context") == 0);
  load_adapters(path, *b.set, b.store);
  CHECK_FALSE(b.set->gate()->context_normalized());
  // bad metadata is an error naming the file, and the store is unchanged
  SafetensorsContents bad = safetensors_load(path);
  bad.metadata["lvla.gate_context"] = R"({"center": [1], "spread": 1})";
  safetensors_save(path, bad.tensors, bad.metadata);
  const Vec<double> before = b.store.group("lora_short").value;
  CHECK_THROWS_WITH(load_adapters(path, *b.set, b.store),
                    Catch::Contains("load_adapters(" + path + ")") && Catch::Contains("center has 1 values"));
  CHECK(b.store.group("lora_short").value == before);
  std::remove(path.c_str());
}

TEST_CASE("lora: loading adapters of other shapes, ranks or kinds throws and changes nothing",
          "[lora][io][bad-input]") {
  const std::string path = temp_path("mismatch");
  AdaptedLayer<double> a(lora_config(AdapterKind::Lora, 3), 8, 6, 1, 2, 151);
  save_adapters(path, *a.set, a.store);
  struct Case { AdapterKind kind; Index rank, in, out; const char* what; };
  for (const Case& c : {Case{AdapterKind::Lora, 3, 7, 6, "in"}, Case{AdapterKind::Lora, 3, 8, 5, "out"},
                        Case{AdapterKind::Lora, 2, 8, 6, "rank"}, Case{AdapterKind::DualLora, 3, 8, 6, "kind"}}) {
    INFO(c.what);
    AdaptedLayer<double> b(lora_config(c.kind, c.rank), c.in, c.out, 1, 2, 152);
    std::vector<Vec<double>> before;
    for (const auto& g : b.store.groups()) before.push_back(g.value);
    CHECK_THROWS_AS(load_adapters(path, *b.set, b.store), Error);
    for (std::size_t g = 0; g < before.size(); ++g) CHECK(b.store.groups()[g].value == before[g]);
  }
  {  // a file for another module name (the Linear outlives the set that adapts it)
    Linear<double> lin;
    AdapterSet<double> set(lora_config(AdapterKind::Lora, 3));
    ParamStore<double> store;
    set.attach(lin, "other", 8, 6);
    set.register_params(store);
    store.finalize();
    CHECK_THROWS_WITH(load_adapters(path, set, store), Catch::Contains("layer.lora_A.weight"));
  }
  {  // the scale's settings: rsLoRA must match, and an alpha of any digits round-trips exactly
    AdapterConfig rs = lora_config(AdapterKind::Lora, 3);
    rs.lora.rslora = true;
    AdaptedLayer<double> b(rs, 8, 6, 1, 2, 153);
    const Vec<double> before = b.store.group("lora").value;
    CHECK_THROWS_WITH(load_adapters(path, *b.set, b.store), Catch::Contains("rslora false, the model's is true"));
    CHECK(b.store.group("lora").value == before);
    AdapterConfig third = lora_config(AdapterKind::Lora, 3);
    third.lora.alpha = 1.0 / 3.0;
    const std::string path3 = temp_path("alpha_third");
    AdaptedLayer<double> c(third, 8, 6, 1, 2, 154), d(third, 8, 6, 1, 2, 155);
    save_adapters(path3, *c.set, c.store);
    CHECK(load_adapters(path3, *d.set, d.store).loaded.size() == 2);
    CHECK(d.store.group("lora").value == c.store.group("lora").value);
    std::remove(path3.c_str());
  }
  std::remove(path.c_str());
}

// ---- the adapter API's guarantees -------------------------------------------------------------

TEST_CASE("lora: skipping the gate's or router's backward is a clear error, not a frozen gate",
          "[lora][bad-input]") {
  for (AdapterKind kind : {AdapterKind::DualLora, AdapterKind::Experts}) {
    INFO(adapter_kind_name(kind));
    AdaptedLayer<double> m(lora_config(kind, 2), 6, 5, 2, 3, 131);
    m.loss();  // forward only (evaluation): nothing is due, so another forward is fine
    CHECK_NOTHROW(m.loss());
    m.dx = Mat<double>::Zero(m.x.rows(), m.in);
    linear_backward(m.lin, m.x, m.wgt, &m.dx, m.cache, m.ctx, m.ws);  // ... but no backward_end()
    CHECK_THROWS_WITH(m.set->forward_begin(m.ctx, m.acache), Catch::Contains("never backpropagated") &&
                                                                  Catch::Contains("backward_end"));
    m.set->backward_end(m.acache);  // the documented order recovers
    CHECK_NOTHROW(m.backward());
    CHECK_NOTHROW(m.loss());
  }
}

TEST_CASE("lora: the per-batch values live in the caller's cache, so batches interleave on one model",
          "[lora]") {
  for (AdapterKind kind : {AdapterKind::DualLora, AdapterKind::Experts}) {
    INFO(adapter_kind_name(kind));
    AdaptedLayer<double> m(lora_config(kind, 2), 6, 5, 2, 3, 141);
    m.backward();  // the reference: one batch alone
    std::vector<Vec<double>> grads;
    for (const auto& g : m.store.groups()) grads.push_back(g.grad);
    const Mat<double> y_ref = m.y;
    // another batch (other contexts and inputs) forwarded through a second cache in between
    Mat<double> c2 = m.context * -0.5, x2 = m.x * 2.0, y2(m.x.rows(), m.out);
    AdapterContext<double> ctx2 = m.ctx;
    ctx2.context = &c2;
    AdapterSetCache<double> cache2;
    LinearCache<double> lcache2;
    m.store.zero_grad();
    m.set->forward_begin(m.ctx, m.acache);
    linear_forward(m.lin, m.x, m.y, m.cache, m.ctx, m.ws);
    m.set->forward_begin(ctx2, cache2);
    linear_forward(m.lin, x2, y2, lcache2, ctx2, m.ws);
    CHECK(rel_diff(y2, m.y) > 1e-3);  // really another batch
    m.dx = Mat<double>::Zero(m.x.rows(), m.in);
    linear_backward(m.lin, m.x, m.wgt, &m.dx, m.cache, m.ctx, m.ws);
    m.set->backward_end(m.acache);
    CHECK(m.y == y_ref);
    for (std::size_t g = 0; g < grads.size(); ++g) CHECK(m.store.groups()[g].grad == grads[g]);
    // an adapted forward without forward_begin's values is refused
    AdapterContext<double> bare = m.ctx;
    bare.batch = nullptr;
    CHECK_THROWS_WITH(linear_forward(m.lin, m.x, m.y, m.cache, bare, m.ws), Catch::Contains("forward_begin"));
  }
}

namespace {

// A toy adapter kind defined entirely here, through the documented adapter concept: a learned
// per-output offset, y += d (one (out) vector per layer), with dL/dd = sum over rows of dL/dy.
struct ToyOffsetAdapter final : LinearAdapter<double> {
  VecMap<double> d{nullptr, 0};             // (out), a view into the store
  mutable VecMap<double> grad{nullptr, 0};  // (out), its gradient view: backward adds into it
  void forward_add(const CRef<double>& x, MRef<double> y, const AdapterContext<double>&,
                   LinearAdapterCache<double>&, GemmWorkspace<double>&) const override {
    LVLA_CHECK(y.cols() == d.size() && y.rows() == x.rows(), "ToyOffsetAdapter: bad shapes");
    y.rowwise() += d.transpose();
  }
  void backward(const CRef<double>&, const CRef<double>& dy, Mat<double>*, const AdapterContext<double>&,
                const LinearAdapterCache<double>&, GemmWorkspace<double>&) const override {
    grad += dy.colwise().sum().transpose();
  }
};

CustomAdapterKind<double> toy_offset_kind() {
  CustomAdapterKind<double> k;
  k.name = "toy_offset";
  k.groups = {{"toy", ParamGroupOptions{0.1, 0.0, false}}};
  k.make = [](Index, Index out, const std::string& module, ParamStore<double>& store) {
    auto a = std::make_unique<ToyOffsetAdapter>();
    store.add("toy", module + ".offset", out, &a->d, &a->grad);
    return std::unique_ptr<LinearAdapter<double>>(std::move(a));
  };
  k.init = [](LinearAdapter<double>& a, Rng&) { static_cast<ToyOffsetAdapter&>(a).d.setZero(); };
  return k;
}

}  // namespace

TEST_CASE("lora: a new adapter kind plugs into AdapterSet without touching the adapter headers",
          "[lora]") {
  AdapterConfig cfg;
  cfg.kind = AdapterKind::Custom;
  ParamStore<double> store;
  store.add_group("backbone", {0.0, 0.0, true});
  Linear<double> lin;
  linear_register(store, "backbone", "proj", 4, 3, true, lin);
  AdapterSet<double> set(cfg, toy_offset_kind());
  set.attach(lin, "proj", 4, 3);
  set.register_params(store);
  store.finalize();
  Rng rng(5);
  linear_init(lin.w, rng);
  set.init(rng);
  CHECK(set.kind_name() == "toy_offset");
  CHECK(set.groups() == std::vector<std::string>{"toy"});
  CHECK(set.param_counts(store).custom == 3);
  CHECK(set.param_counts(store).total() == 3);
  CHECK_FALSE(lin.trainable);  // W0 is frozen whatever the kind

  Mat<double> x(2, 4), y(2, 3), y0(2, 3), dx = Mat<double>::Zero(2, 4);
  rng.fill_normal(x);
  LinearCache<double> cache;
  AdapterContext<double> ctx;
  GemmWorkspace<double> ws;
  linear_forward(lin.w, x, y0, ws);
  store.group("toy").value << 1.0, -2.0, 0.5;
  linear_forward(lin, x, y, cache, ctx, ws);
  CHECK(max_abs(Mat<double>(y - y0 - Mat<double>::Ones(2, 1) * Vec<double>(store.group("toy").value).transpose())) < 1e-15);
  store.zero_grad();
  Mat<double> dy(2, 3);
  dy << 1, 2, 3, 4, 5, 6;
  linear_backward(lin, x, dy, &dx, cache, ctx, ws);
  CHECK(max_abs(Mat<double>(store.group("toy").grad.transpose() - Mat<double>(dy.colwise().sum()))) < 1e-15);
  const Vec<double> backbone = store.group("backbone").value;
  AdamW<double>(store).step(store);
  CHECK(store.group("backbone").value == backbone);  // only the toy group moved

  // a custom kind is refused where it cannot be honoured
  CHECK_THROWS_WITH(AdapterSet<double>(cfg), Catch::Contains("CustomAdapterKind"));
  CustomAdapterKind<double> clash = toy_offset_kind();
  clash.groups = {{"lora", ParamGroupOptions{}}};
  CHECK_THROWS_WITH(AdapterSet<double>(cfg, clash), Catch::Contains("built-in group name 'lora'"));
  CustomAdapterKind<double> no_make = toy_offset_kind();
  no_make.make = nullptr;
  CHECK_THROWS_WITH(AdapterSet<double>(cfg, no_make), Catch::Contains("make and init"));
}
