// Tests of lvla's nn layers: central-difference gradient checks in double for every layer and
// for a whole 2-layer transformer under a prefix-LM mask, float-vs-double agreement, memory
// (KV-cache) attention against full recomputation, masks, and invalid input.
#include <catch2/catch.hpp>

#include <functional>

#include "lvla/nn/nn.hpp"
#include "support/gradcheck.hpp"

using namespace lvla;
using lvla_test::grad_check;

namespace {

constexpr double kTol = 1e-6;

// Loss L = sum(weights .* y) so dL/dy = weights.
struct Harness {
  ParamStore<double> store;
  GemmWorkspace<double> ws;
  Rng rng{123};
  Mat<double> x, dx, y, weights;
  std::function<void()> forward;          // reads x, writes y
  std::function<void()> backward;         // reads weights as dy, adds into dx and store grads
  double loss() {
    forward();
    return (y.array() * weights.array()).sum();
  }
  void run_backward() {
    forward();
    weights.resize(y.rows(), y.cols());
    store.zero_grad();
    dx = Mat<double>::Zero(x.rows(), x.cols());
    backward();
  }
  // Checks all trainable groups and the input gradient.
  void check_all(const std::string& what, bool check_input = true) {
    for (auto& g : store.groups()) {
      if (g.options.frozen) continue;
      const Vec<double> analytic = g.grad;
      auto r = grad_check(g.value.data(), analytic.data(), g.value.size(), [&] { return loss(); });
      INFO(r.describe(what + " params[" + g.name + "]"));
      CHECK(r.max_rel_error < kTol);
    }
    if (check_input) {
      const Mat<double> analytic = dx;
      auto r = grad_check(x.data(), analytic.data(), x.size(), [&] { return loss(); });
      INFO(r.describe(what + " input"));
      CHECK(r.max_rel_error < kTol);
    }
  }
  void randomize_weights(Index rows, Index cols) {
    weights.resize(rows, cols);
    rng.fill_normal(weights);
  }
  // Non-trivial values for every parameter (gains away from 1, biases away from 0).
  void randomize_params(double stddev = 0.3) {
    for (auto& g : store.groups()) rng.fill_normal(g.value, stddev);
  }
};

BlockConfig tiny_block(NormKind norm = NormKind::LayerNorm, MlpKind mlp = MlpKind::GeGLU) {
  BlockConfig cfg;
  cfg.dim = 8;
  cfg.heads = 2;
  cfg.mlp_hidden = 12;
  cfg.mlp = mlp;
  cfg.norm.kind = norm;
  cfg.bias = true;
  return cfg;
}

}  // namespace

TEST_CASE("linear: gradients match central differences", "[nn][grad]") {
  for (bool bias : {true, false}) {
    Harness h;
    h.store.add_group("g");
    LinearParams<double> p, g;
    linear_register(h.store, "g", "lin", 5, 4, bias, p, &g);
    h.store.finalize();
    linear_init(p, h.rng);
    h.x.resize(3, 5);
    h.rng.fill_normal(h.x);
    h.y.resize(3, 4);
    h.forward = [&] { linear_forward(p, h.x, h.y, h.ws); };
    h.randomize_weights(3, 4);
    h.backward = [&] { linear_backward(p, h.x, h.weights, &h.dx, &g, h.ws); };
    h.run_backward();
    h.check_all(bias ? "linear+bias" : "linear");
  }
}

TEST_CASE("linear: a frozen module gives the input gradient and no parameter gradient", "[nn][grad]") {
  Harness h;
  h.store.add_group("g", {1e-3, 0.0, true});
  Linear<double> lin;
  linear_register(h.store, "g", "lin", 5, 4, true, lin);
  h.store.finalize();
  linear_init(lin.w, h.rng);
  lin.trainable = false;
  LinearCache<double> cache;
  AdapterContext<double> actx;
  h.x.resize(3, 5);
  h.rng.fill_normal(h.x);
  h.y.resize(3, 4);
  h.forward = [&] { linear_forward(lin, h.x, h.y, cache, actx, h.ws); };
  h.randomize_weights(3, 4);
  h.backward = [&] { linear_backward(lin, h.x, h.weights, &h.dx, cache, actx, h.ws); };
  h.run_backward();
  REQUIRE(h.store.group("g").grad.norm() == 0.0);
  h.check_all("frozen linear");
}

TEST_CASE("norms: LayerNorm and RMSNorm gradients", "[nn][grad]") {
  for (NormKind kind : {NormKind::LayerNorm, NormKind::RMSNorm}) {
    Harness h;
    h.store.add_group("g");
    NormConfig cfg{kind, 1e-5};
    NormParams<double> p, g;
    norm_register(h.store, "g", "norm", 6, cfg, p, &g);
    h.store.finalize();
    h.randomize_params(0.5);
    p.gain.array() += 1.0;
    NormCache<double> cache;
    h.x.resize(4, 6);
    h.rng.fill_normal(h.x);
    h.y.resize(4, 6);
    h.forward = [&] { norm_forward(cfg, p, h.x, h.y, cache); };
    h.randomize_weights(4, 6);
    h.backward = [&] { norm_backward(cfg, p, cache, h.weights, h.dx, &g); };
    h.run_backward();
    h.check_all(kind == NormKind::LayerNorm ? "layernorm" : "rmsnorm");
  }
}

TEST_CASE("norms: LayerNorm output has zero mean and unit variance per row", "[nn]") {
  NormConfig cfg{NormKind::LayerNorm, 1e-9};
  ParamStore<double> store;
  store.add_group("g");
  NormParams<double> p;
  norm_register(store, "g", "n", 16, cfg, p, static_cast<NormParams<double>*>(nullptr));
  store.finalize();
  norm_init(p);
  Rng rng(1);
  Mat<double> x(3, 16), y(3, 16);
  rng.fill_normal(x, 3.0);
  NormCache<double> cache;
  norm_forward(cfg, p, x, y, cache);
  for (Index i = 0; i < 3; ++i) {
    CHECK(y.row(i).mean() == Approx(0.0).margin(1e-12));
    CHECK(y.row(i).squaredNorm() / 16 == Approx(1.0).epsilon(1e-6));
  }
}

TEST_CASE("activations: GELU (tanh) and SiLU values and gradients", "[nn][grad]") {
  CHECK(detail::gelu_tanh(1.0) == Approx(0.8411919906082768).epsilon(1e-12));
  CHECK(detail::silu(1.0) == Approx(0.7310585786300049).epsilon(1e-12));
  CHECK(detail::silu(-800.0) == Approx(0.0).margin(1e-300));
  for (Activation a : {Activation::Gelu, Activation::Silu}) {
    Harness h;
    h.x.resize(3, 7);
    h.rng.fill_normal(h.x, 2.0);
    h.y.resize(3, 7);
    h.forward = [&] { activation_forward<double>(a, h.x, h.y); };
    h.randomize_weights(3, 7);
    h.backward = [&] { activation_backward<double>(a, h.x, h.weights, h.dx); };
    h.run_backward();
    h.check_all(a == Activation::Gelu ? "gelu" : "silu");
  }
}

TEST_CASE("mlp: plain and gated MLP gradients", "[nn][grad]") {
  for (MlpKind kind : {MlpKind::Gelu, MlpKind::Silu, MlpKind::GeGLU, MlpKind::SwiGLU}) {
    Harness h;
    h.store.add_group("g");
    MlpConfig cfg{6, 10, 5, kind, true};
    MlpParams<double> p;
    mlp_register(h.store, "g", "mlp", cfg, p);
    h.store.finalize();
    h.randomize_params(0.4);
    MlpCache<double> cache;
    AdapterContext<double> actx;
    h.x.resize(4, 6);
    h.rng.fill_normal(h.x);
    h.y.resize(4, 5);
    h.forward = [&] { mlp_forward(cfg, p, h.x, h.y, cache, actx, h.ws); };
    h.randomize_weights(4, 5);
    h.backward = [&] { mlp_backward(cfg, p, h.x, cache, h.weights, &h.dx, actx, h.ws); };
    h.run_backward();
    h.check_all("mlp kind " + std::to_string(static_cast<int>(kind)));
  }
}

TEST_CASE("embedding: gather forward and scatter-add backward", "[nn][grad]") {
  Harness h;
  h.store.add_group("g");
  EmbeddingParams<double> p, g;
  embedding_register(h.store, "g", "emb", 5, 3, p, &g);
  h.store.finalize();
  embedding_init(p, h.rng, 1.0);
  std::vector<int> ids{4, 1, 4, 0};
  h.x.resize(1, 1);
  h.y.resize(4, 3);
  h.forward = [&] { embedding_forward(p, ids, h.y); };
  h.randomize_weights(4, 3);
  h.backward = [&] { embedding_backward(ids, h.weights, g); };
  h.run_backward();
  CHECK(h.y.row(0) == p.table.row(4));
  h.check_all("embedding", false);
}

TEST_CASE("attention: gradients with a mask, padding, rotary positions and memory", "[nn][grad]") {
  for (int variant : {0, 1, 2}) {  // rotary by index, pi0's valid positions, no rotary
    const bool rotary = variant < 2;
    Harness h;
    h.store.add_group("g");
    AttentionConfig cfg{8, 2, rotary, 10000.0, true, variant == 1};
    AttentionParams<double> p;
    attention_register(h.store, "g", "attn", cfg, p);
    h.store.finalize();
    h.randomize_params(0.5);
    const Index batch = 2, tq = 3, tm = 4;
    Mat<double> m(batch * tm, 8), dm;
    h.rng.fill_normal(m);
    std::vector<int> ar{0, 0, 0, 0, 1, 1, 0};
    Mask full = make_prefix_lm_mask(ar);
    Mask mask = full.bottomRows(tq);
    Mask valid = Mask::Ones(batch, tm + tq);
    // a padded memory token of sample 1 (at the memory's end for valid positions, which need
    // that) and, there, a padded query token in the middle (its position repeats the one before)
    if (variant == 1) {
      valid(1, 3) = 0;
      valid(1, tm + 1) = 0;
    } else {
      valid(1, 2) = 0;
    }
    AttentionMemory<double> mem;
    AttentionMemoryCache<double> mcache;
    AttentionCache<double> cache;
    AdapterContext<double> actx;
    h.x.resize(batch * tq, 8);
    h.rng.fill_normal(h.x);
    h.y.resize(batch * tq, 8);
    h.forward = [&] {
      attention_memory_forward(cfg, p, m, batch, mem, mcache, actx, h.ws);
      attention_forward(cfg, p, h.x, batch, &mem, &mask, &valid, h.y, cache, actx, h.ws);
    };
    h.randomize_weights(batch * tq, 8);
    Mat<double> dk, dv;
    h.backward = [&] {
      dm = Mat<double>::Zero(m.rows(), m.cols());
      attention_backward(cfg, p, h.x, cache, h.weights, &h.dx, &dk, &dv, actx, h.ws);
      attention_memory_backward(cfg, p, m, batch, mcache, dk, dv, &dm, actx, h.ws);
    };
    h.run_backward();
    h.check_all(variant == 0 ? "attention+rotary" : variant == 1 ? "attention+valid positions" : "attention");
    const Mat<double> analytic = dm;
    auto r = grad_check(m.data(), analytic.data(), m.size(), [&] { return h.loss(); });
    INFO(r.describe("attention memory tokens"));
    CHECK(r.max_rel_error < kTol);
    // the padded memory token of sample 1 receives no gradient
    CHECK(dm.row(1 * tm + (variant == 1 ? 3 : 2)).norm() == 0.0);
  }
}

TEST_CASE("rotary_apply_at: the positions' rotation equals rotary_apply's, and its inverse undoes it", "[nn]") {
  Rng rng(8);
  Mat<double> x(2 * 5, 12), a = x, b;
  rng.fill_normal(x);
  a = x;
  b = x;
  RotaryTable<double> ta, tb;
  rotary_apply(a, 5, 3, 7, 10000.0, ta);  // rows at 7..11 in each of two samples
  std::vector<Index> pos;
  for (Index r = 0; r < 10; ++r) pos.push_back(7 + r % 5);
  rotary_apply_at(b, 3, pos, 10000.0, tb);
  CHECK(a == b);
  // repeated and unordered positions; the inverse restores x
  Mat<double> c = x;
  std::vector<Index> odd{3, 3, 0, 9, 2, 2, 2, 5, 1, 0};
  rotary_apply_at(c, 3, odd, 10000.0, tb);
  CHECK((c - x).norm() > 1e-3);
  rotary_apply_at(c, 3, odd, 10000.0, tb, true);
  CHECK((c - x).cwiseAbs().maxCoeff() < 1e-14);
  CHECK_THROWS_WITH(rotary_apply_at(c, 3, std::vector<Index>{1, 2}, 10000.0, tb), Catch::Contains("2 positions for 10 rows"));
}

TEST_CASE("attention: with pi0's valid positions the memory's trailing padding changes nothing", "[nn]") {
  // Sample A reads 3 memory tokens, sample B the same 3 followed by 2 padded ones; the queries
  // are the same. With valid positions B's output equals A's (the suffix starts right after the
  // last valid token); by index B's queries sit 2 positions later and the output moves.
  for (bool valid_positions : {true, false}) {
    ParamStore<double> store;
    store.add_group("g");
    AttentionConfig cfg{8, 2, true, 10000.0, false, valid_positions};
    AttentionParams<double> p;
    attention_register(store, "g", "attn", cfg, p);
    store.finalize();
    Rng rng(4);
    for (auto& g : store.groups()) rng.fill_normal(g.value, 0.6);
    GemmWorkspace<double> ws;
    AdapterContext<double> actx;
    const Index tq = 3;
    Mat<double> mem_a(3, 8), x(tq, 8);
    rng.fill_normal(mem_a);
    rng.fill_normal(x);
    Mat<double> mem_b = Mat<double>::Zero(5, 8);
    mem_b.topRows(3) = mem_a;
    mem_b.bottomRows(2).setConstant(7.0);  // padding: whatever it holds
    auto run = [&](const Mat<double>& m, const Mask& valid) {
      AttentionMemory<double> mem;
      AttentionMemoryCache<double> mc;
      AttentionCache<double> cache;
      attention_memory_forward(cfg, p, m, 1, mem, mc, actx, ws);
      Mat<double> y(tq, 8);
      attention_forward(cfg, p, x, 1, &mem, nullptr, &valid, y, cache, actx, ws);
      return y;
    };
    const Mask valid_a = Mask::Ones(1, 3 + tq);
    Mask valid_b = Mask::Ones(1, 5 + tq);
    valid_b(0, 3) = valid_b(0, 4) = 0;
    const double diff = (run(mem_a, valid_a) - run(mem_b, valid_b)).cwiseAbs().maxCoeff();
    INFO("valid_positions " << valid_positions << ": max difference " << diff);
    if (valid_positions) CHECK(diff < 1e-13);
    else CHECK(diff > 1e-4);
    if (valid_positions) {
      // valid positions need the memory's padding at its end
      Mask holes = valid_b;
      holes(0, 1) = 0;
      CHECK_THROWS_WITH(run(mem_b, holes), Catch::Contains("padding must come at its end"));
    }
  }
}

TEST_CASE("attention: reading a cached prefix equals full recomputation", "[nn]") {
  ParamStore<double> store;
  store.add_group("g");
  AttentionConfig cfg{8, 2, true, 10000.0, false};
  AttentionParams<double> p;
  attention_register(store, "g", "attn", cfg, p);
  store.finalize();
  Rng rng(5);
  attention_init(p, rng);
  GemmWorkspace<double> ws;
  AdapterContext<double> actx;
  const Index batch = 2, tp = 5, ts = 3, t = tp + ts;
  // pi0 flags: prefix 0..., state 1, first action 1, rest 0
  std::vector<int> ar{0, 0, 0, 0, 0, 1, 1, 0};
  Mask full = make_prefix_lm_mask(ar);
  Mat<double> seq(batch * t, 8);
  rng.fill_normal(seq);
  // full recomputation over the concatenated sequence
  Mat<double> y_full(batch * t, 8);
  AttentionCache<double> c_full;
  attention_forward(cfg, p, seq, batch, nullptr, &full, nullptr, y_full, c_full, actx, ws);
  // prefix as memory, suffix as queries
  Mat<double> prefix(batch * tp, 8), suffix(batch * ts, 8), y_suf(batch * ts, 8);
  for (Index b = 0; b < batch; ++b) {
    prefix.middleRows(b * tp, tp) = seq.middleRows(b * t, tp);
    suffix.middleRows(b * ts, ts) = seq.middleRows(b * t + tp, ts);
  }
  AttentionMemory<double> mem;
  AttentionMemoryCache<double> mc;
  attention_memory_forward(cfg, p, prefix, batch, mem, mc, actx, ws);
  Mask suffix_mask = full.bottomRows(ts);
  AttentionCache<double> c_suf;
  for (int step = 0; step < 3; ++step) {  // the cached memory is reused across calls
    attention_forward(cfg, p, suffix, batch, &mem, &suffix_mask, nullptr, y_suf, c_suf, actx, ws);
    for (Index b = 0; b < batch; ++b)
      CHECK((y_suf.middleRows(b * ts, ts) - y_full.middleRows(b * t + tp, ts)).norm() < 1e-12);
  }
  // and the prefix rows of the full pass do not depend on the suffix
  Mat<double> seq2 = seq;
  seq2.row(t - 1).setConstant(9.0);
  Mat<double> y2(batch * t, 8);
  attention_forward(cfg, p, seq2, batch, nullptr, &full, nullptr, y2, c_full, actx, ws);
  CHECK((y2.topRows(tp) - y_full.topRows(tp)).norm() < 1e-12);
}

TEST_CASE("mask: the cumsum rule matches hand-written pi0 masks", "[nn]") {
  // 2 prefix tokens, state, 2 action tokens
  Mask m = make_prefix_lm_mask({0, 0, 1, 1, 0});
  Mask expect(5, 5);
  expect << 1, 1, 0, 0, 0,   // prefix sees prefix
            1, 1, 0, 0, 0,
            1, 1, 1, 0, 0,   // state sees prefix + itself
            1, 1, 1, 1, 1,   // actions see everything
            1, 1, 1, 1, 1;
  CHECK(m == expect);
  CHECK(make_prefix_lm_mask({1, 1, 1}) == make_causal_mask(3));
  CHECK(make_prefix_lm_mask({0, 0, 0}) == make_full_mask(3, 3));
  std::vector<unsigned char> valid{1, 0, 1};
  Mask pm = make_prefix_lm_mask({0, 0, 0}, &valid);
  Mask pexpect(3, 3);
  pexpect << 1, 0, 1, 0, 0, 0, 1, 0, 1;
  CHECK(pm == pexpect);
}

TEST_CASE("block: pre-norm block gradients with memory, for both norms and MLP kinds", "[nn][grad]") {
  for (auto kinds : {std::make_pair(NormKind::LayerNorm, MlpKind::GeGLU),
                     std::make_pair(NormKind::RMSNorm, MlpKind::SwiGLU)}) {
    Harness h;
    h.store.add_group("g");
    BlockConfig cfg = tiny_block(kinds.first, kinds.second);
    BlockParams<double> p;
    block_register(h.store, "g", "blk", cfg, p);
    h.store.finalize();
    h.randomize_params(0.4);
    p.norm1.gain.array() += 1.0;
    p.norm2.gain.array() += 1.0;
    const Index batch = 2, tq = 3, tm = 2;
    Mat<double> m(batch * tm, 8), dm;
    h.rng.fill_normal(m);
    BlockMemory<double> mem;
    BlockCache<double> cache;
    AdapterContext<double> actx;
    h.x.resize(batch * tq, 8);
    h.rng.fill_normal(h.x);
    h.y.resize(batch * tq, 8);
    h.forward = [&] {
      block_memory_forward(cfg, p, m, batch, mem, actx, h.ws);
      block_forward(cfg, p, h.x, batch, &mem, nullptr, nullptr, h.y, cache, actx, h.ws);
    };
    h.randomize_weights(batch * tq, 8);
    h.backward = [&] {
      dm = Mat<double>::Zero(m.rows(), m.cols());
      block_backward(cfg, p, h.x, cache, &mem, h.weights, h.dx, actx, h.ws);
      block_memory_backward(cfg, p, batch, mem, &dm, actx, h.ws);
    };
    h.run_backward();
    h.check_all("block");
    const Mat<double> analytic = dm;
    auto r = grad_check(m.data(), analytic.data(), m.size(), [&] { return h.loss(); });
    INFO(r.describe("block memory"));
    CHECK(r.max_rel_error < kTol);
  }
}

TEST_CASE("transformer: whole 2-layer stack under a prefix-LM mask", "[nn][grad]") {
  Harness h;
  h.store.add_group("g");
  TransformerConfig cfg{tiny_block(), 2, true};
  TransformerParams<double> p;
  transformer_register(h.store, "g", "tf", cfg, p);
  h.store.finalize();
  h.randomize_params(0.4);
  for (auto& b : p.blocks) {
    b.norm1.gain.array() += 1.0;
    b.norm2.gain.array() += 1.0;
  }
  p.norm.gain.array() += 1.0;
  const Index batch = 2, t = 6;
  Mask mask = make_prefix_lm_mask({0, 0, 0, 1, 1, 0});
  TransformerCache<double> cache;
  AdapterContext<double> actx;
  h.x.resize(batch * t, 8);
  h.rng.fill_normal(h.x);
  h.y.resize(batch * t, 8);
  h.forward = [&] { transformer_forward(cfg, p, h.x, batch, nullptr, &mask, nullptr, h.y, cache, actx, h.ws); };
  h.randomize_weights(batch * t, 8);
  h.backward = [&] { transformer_backward(cfg, p, cache, nullptr, h.weights, h.dx, actx, h.ws); };
  h.run_backward();
  h.check_all("2-layer transformer");
}

TEST_CASE("transformer: decoder reading memory, gradients into the memory tokens", "[nn][grad]") {
  Harness h;
  h.store.add_group("g");
  TransformerConfig cfg{tiny_block(NormKind::RMSNorm, MlpKind::GeGLU), 2, true};
  TransformerParams<double> p;
  transformer_register(h.store, "g", "dec", cfg, p);
  h.store.finalize();
  h.randomize_params(0.4);
  const Index batch = 2, tm = 3, ts = 3;
  Mat<double> m(batch * tm, 8), dm;
  h.rng.fill_normal(m);
  Mask mask = make_prefix_lm_mask({0, 0, 0, 1, 1, 0}).bottomRows(ts);
  TransformerMemory<double> mem;
  TransformerCache<double> cache;
  AdapterContext<double> actx;
  h.x.resize(batch * ts, 8);
  h.rng.fill_normal(h.x);
  h.y.resize(batch * ts, 8);
  h.forward = [&] {
    transformer_memory_forward(cfg, p, m, batch, mem, actx, h.ws);
    transformer_forward(cfg, p, h.x, batch, &mem, &mask, nullptr, h.y, cache, actx, h.ws);
  };
  h.randomize_weights(batch * ts, 8);
  h.backward = [&] {
    dm = Mat<double>::Zero(m.rows(), m.cols());
    transformer_backward(cfg, p, cache, &mem, h.weights, h.dx, actx, h.ws);
    transformer_memory_backward(cfg, p, mem, &dm, actx, h.ws);
  };
  h.run_backward();
  h.check_all("decoder");
  const Mat<double> analytic = dm;
  auto r = grad_check(m.data(), analytic.data(), m.size(), [&] { return h.loss(); });
  INFO(r.describe("decoder memory"));
  CHECK(r.max_rel_error < kTol);
}

TEST_CASE("transformer: float agrees with double", "[nn]") {
  TransformerConfig cfg{tiny_block(), 2, true};
  cfg.block.dim = 16;
  cfg.block.heads = 4;
  cfg.block.mlp_hidden = 32;
  ParamStore<double> sd;
  ParamStore<float> sf;
  sd.add_group("g");
  sf.add_group("g");
  TransformerParams<double> pd;
  TransformerParams<float> pf;
  transformer_register(sd, "g", "tf", cfg, pd);
  transformer_register(sf, "g", "tf", cfg, pf);
  sd.finalize();
  sf.finalize();
  Rng rng(8);
  transformer_init(cfg, pd, rng);
  sf.groups()[0].value = sd.groups()[0].value.cast<float>();
  const Index batch = 2, t = 7;
  Mat<double> xd(batch * t, 16), yd(batch * t, 16), dyd(batch * t, 16), dxd = Mat<double>::Zero(batch * t, 16);
  rng.fill_normal(xd);
  rng.fill_normal(dyd);
  Mat<float> xf = xd.cast<float>(), yf(batch * t, 16), dyf = dyd.cast<float>(), dxf = Mat<float>::Zero(batch * t, 16);
  Mask mask = make_prefix_lm_mask({0, 0, 0, 0, 1, 1, 0});
  TransformerCache<double> cd;
  TransformerCache<float> cf;
  GemmWorkspace<double> wsd;
  GemmWorkspace<float> wsf;
  AdapterContext<double> ad;
  AdapterContext<float> af;
  transformer_forward(cfg, pd, xd, batch, nullptr, &mask, nullptr, yd, cd, ad, wsd);
  transformer_forward(cfg, pf, xf, batch, nullptr, &mask, nullptr, yf, cf, af, wsf);
  CHECK((yf.cast<double>() - yd).norm() <= 1e-4 * yd.norm());
  transformer_backward(cfg, pd, cd, nullptr, dyd, dxd, ad, wsd);
  transformer_backward(cfg, pf, cf, nullptr, dyf, dxf, af, wsf);
  CHECK((dxf.cast<double>() - dxd).norm() <= 1e-4 * dxd.norm());
  const Vec<double>& gd = sd.groups()[0].grad;
  CHECK((sf.groups()[0].grad.cast<double>() - gd).norm() <= 1e-4 * gd.norm());
}

TEST_CASE("transformer: forward and backward allocate nothing once warmed up", "[nn]") {
  TransformerConfig cfg{tiny_block(), 2, true};
  cfg.block.dim = 64;
  cfg.block.heads = 4;
  cfg.block.mlp_hidden = 128;
  ParamStore<float> store;
  store.add_group("g");
  TransformerParams<float> p;
  transformer_register(store, "g", "tf", cfg, p);
  store.finalize();
  Rng rng(2);
  transformer_init(cfg, p, rng);
  const Index batch = 2, tm = 9, ts = 5;
  Mat<float> m(batch * tm, 64), x(batch * ts, 64), y(batch * ts, 64), dy(batch * ts, 64), dx(batch * ts, 64);
  rng.fill_normal(m);
  rng.fill_normal(x);
  rng.fill_normal(dy);
  TransformerMemory<float> mem;
  TransformerCache<float> cache;
  AdapterContext<float> actx;
  GemmWorkspace<float> ws;
  auto step = [&] {
    transformer_memory_forward(cfg, p, m, batch, mem, actx, ws);
    transformer_forward(cfg, p, x, batch, &mem, nullptr, nullptr, y, cache, actx, ws);
    dx.setZero();
    transformer_backward(cfg, p, cache, &mem, dy, dx, actx, ws);
  };
  step();
  Eigen::internal::set_is_malloc_allowed(false);
  bool allocated = false;
  try {
    step();
  } catch (const lvla_test::EigenAssertion&) {
    allocated = true;
  }
  Eigen::internal::set_is_malloc_allowed(true);
  CHECK_FALSE(allocated);
}

TEST_CASE("embeddings: time embedding closed form and patchify layout", "[nn]") {
  Vec<double> t(2);
  t << 0.25, 1.0;
  Mat<double> e(2, 8);
  time_embedding<double>(t, e);
  // periods 4e-3 * 1000^(j/3), j = 0..3
  for (Index j = 0; j < 4; ++j) {
    const double period = 4e-3 * std::pow(1000.0, j / 3.0);
    CHECK(e(0, j) == Approx(std::sin(2 * M_PI * 0.25 / period)).margin(1e-12));
    CHECK(e(1, 4 + j) == Approx(std::cos(2 * M_PI * 1.0 / period)).margin(1e-12));
  }
  std::vector<std::uint8_t> img(4 * 4 * 3);
  for (std::size_t i = 0; i < img.size(); ++i) img[i] = static_cast<std::uint8_t>(i * 5);
  Mat<double> patches(4, 12);
  patchify<double>(img.data(), 4, 4, 3, 2, patches);
  // patch 1 (top-right), pixel (0, 0) of the patch is image pixel (0, 2), channel 1
  CHECK(patches(1, 1) == Approx(img[(0 * 4 + 2) * 3 + 1] * 2.0 / 255.0 - 1.0));
  // patch 2 (bottom-left), pixel (1, 1) of the patch is image pixel (3, 1), channel 2
  CHECK(patches(2, (1 * 2 + 1) * 3 + 2) == Approx(img[(3 * 4 + 1) * 3 + 2] * 2.0 / 255.0 - 1.0));
}

TEST_CASE("loss: weighted MSE value and gradient", "[nn][grad]") {
  Rng rng(3);
  Mat<double> pred(6, 2), target(6, 2), dpred;
  rng.fill_normal(pred);
  rng.fill_normal(target);
  Vec<double> w(3);
  w << 0.5, 0.0, 2.0;
  Vec<double> per;
  const double l = mse_loss<double>(pred, target, w, &per, &dpred);
  const double expect0 = (pred.topRows(2) - target.topRows(2)).squaredNorm() / 4;
  CHECK(per[0] == Approx(expect0));
  CHECK(l == Approx(0.5 * per[0] + 2.0 * per[2]));
  CHECK(dpred.middleRows(2, 2).norm() == 0.0);
  const Mat<double> analytic = dpred;
  auto r = grad_check(pred.data(), analytic.data(), pred.size(),
                      [&] { return mse_loss<double>(pred, target, w, nullptr, nullptr); });
  INFO(r.describe("mse"));
  CHECK(r.max_rel_error < kTol);
}

TEST_CASE("nn: invalid shapes and configs throw lvla::Error", "[nn][bad-input]") {
  ParamStore<float> store;
  store.add_group("g");
  LinearParams<float> lp;
  REQUIRE_THROWS_AS(linear_register(store, "g", "bad", 0, 3, false, lp, static_cast<LinearParams<float>*>(nullptr)), Error);
  linear_register(store, "g", "lin", 4, 3, true, lp, static_cast<LinearParams<float>*>(nullptr));
  BlockConfig bad = tiny_block();
  bad.heads = 3;  // 8 not divisible by 3
  BlockParams<float> bp;
  REQUIRE_THROWS_AS(block_register(store, "g", "blk", bad, bp), Error);
  store.finalize();
  GemmWorkspace<float> ws;
  Mat<float> x(2, 5), y(2, 3);
  x.setOnes();
  REQUIRE_THROWS_AS(linear_forward(lp, x, y, ws), Error);  // wrong input width
  Mat<float> x4(2, 4), y_bad(3, 3);
  x4.setOnes();
  REQUIRE_THROWS_AS(linear_forward(lp, x4, y_bad, ws), Error);  // wrong output rows
  LinearParams<float> unbound;
  REQUIRE_THROWS_AS(linear_forward(unbound, x4, y, ws), Error);

  REQUIRE_THROWS_AS(make_prefix_lm_mask({}), Error);
  REQUIRE_THROWS_AS(make_prefix_lm_mask({0, 2}), Error);

  EmbeddingParams<float> ep;
  ParamStore<float> s2;
  s2.add_group("g");
  embedding_register(s2, "g", "e", 4, 2, ep, static_cast<EmbeddingParams<float>*>(nullptr));
  s2.finalize();
  Mat<float> ey(1, 2);
  REQUIRE_THROWS_AS(embedding_forward(ep, {7}, ey), Error);
  REQUIRE_THROWS_AS(embedding_forward(ep, {-1}, ey), Error);

  // attention: rows not divisible by batch, wrong mask shape
  ParamStore<float> s3;
  s3.add_group("g");
  AttentionConfig acfg{8, 2, true, 10000.0, false};
  AttentionParams<float> ap;
  attention_register(s3, "g", "a", acfg, ap);
  s3.finalize();
  AttentionCache<float> ac;
  AdapterContext<float> actx;
  Mat<float> ax(5, 8), ay(5, 8);
  ax.setOnes();
  REQUIRE_THROWS_AS(attention_forward(acfg, ap, ax, 2, nullptr, nullptr, nullptr, ay, ac, actx, ws), Error);
  Mask wrong = make_full_mask(4, 4);
  REQUIRE_THROWS_AS(attention_forward(acfg, ap, ax, 1, nullptr, &wrong, nullptr, ay, ac, actx, ws), Error);
  for (const double base : {0.0, -2.0, std::nan("")}) {  // every frequency would be inf or NaN
    AttentionConfig bad_base = acfg;
    bad_base.rope_base = base;
    CHECK_THROWS_WITH(bad_base.validate("attention"), Catch::Contains("rope_base > 0"));
  }

  Vec<float> t(2);
  Mat<float> odd(2, 5);
  REQUIRE_THROWS_AS(time_embedding<float>(t, odd), Error);
  std::vector<std::uint8_t> img(5 * 4 * 3);
  Mat<float> patches(4, 12);
  REQUIRE_THROWS_AS(patchify<float>(img.data(), 5, 4, 3, 2, patches), Error);

  Mat<float> pred(4, 2), target(4, 3);
  Vec<float> w(2);
  REQUIRE_THROWS_AS(mse_loss<float>(pred, pred, Vec<float>(3), nullptr, nullptr), Error);
  REQUIRE_THROWS_AS(mse_loss<float>(pred, target, w, nullptr, nullptr), Error);
}

TEST_CASE("nn: parameters, gradients and memory that do not fit the layer throw lvla::Error", "[nn][bad-input]") {
  ParamStore<double> store;
  store.add_group("g");
  NormParams<double> rms, grms;
  norm_register(store, "g", "rms", 4, NormConfig{NormKind::RMSNorm, 1e-5}, rms, &grms);
  LinearParams<double> lp, glp;
  linear_register(store, "g", "lin", 4, 3, true, lp, &glp);
  store.finalize();
  Mat<double> x = Mat<double>::Ones(2, 4), y(2, 4), dx = Mat<double>::Zero(2, 4);
  NormCache<double> cache;

  // RMSNorm parameters (no bias) under a LayerNorm config: was a null bias dereference
  const NormConfig layer{NormKind::LayerNorm, 1e-5};
  CHECK_THROWS_WITH(norm_forward(layer, rms, x, y, cache), Catch::Contains("LayerNorm needs a bias"));
  const NormConfig rms_cfg{NormKind::RMSNorm, 1e-5};
  norm_forward(rms_cfg, rms, x, y, cache);  // the matching config works
  CHECK_THROWS_WITH(norm_backward(layer, rms, cache, y, dx, &grms), Catch::Contains("LayerNorm needs a bias"));
  Vec<double> short_gain(3);
  NormParams<double> bad_grad;
  rebind(bad_grad.gain, short_gain.data(), 3);
  CHECK_THROWS_WITH(norm_backward(rms_cfg, rms, cache, y, dx, &bad_grad), Catch::Contains("gain gradient has 3"));
  NormCache<double> stale = cache;
  stale.rstd.resize(5);
  CHECK_THROWS_WITH(norm_backward(rms_cfg, rms, stale, y, dx, &grms), Catch::Contains("the cache holds 5"));
  norm_backward(rms_cfg, rms, cache, y, dx, &grms);

  // a bias of the wrong size, in the parameters or in the gradient
  GemmWorkspace<double> ws;
  Mat<double> ly(2, 3), ldx = Mat<double>::Zero(2, 4), dy = Mat<double>::Ones(2, 3);
  Vec<double> bias5(5);
  LinearParams<double> wrong_bias = lp;
  rebind(wrong_bias.bias, bias5.data(), 5);
  CHECK_THROWS_WITH(linear_forward(wrong_bias, x, ly, ws), Catch::Contains("bias has 5 values"));
  LinearParams<double> wrong_grad = glp;
  rebind(wrong_grad.bias, bias5.data(), 2);
  CHECK_THROWS_WITH(linear_backward(lp, x, dy, &ldx, &wrong_grad, ws), Catch::Contains("bias gradient has 2"));
  linear_backward(lp, x, dy, &ldx, &glp, ws);

  // memory gradients of another model (here: none prepared)
  ParamStore<double> s2;
  s2.add_group("g");
  TransformerConfig tcfg{tiny_block(), 2, true};
  TransformerParams<double> tp;
  transformer_register(s2, "g", "tf", tcfg, tp);
  s2.finalize();
  TransformerMemory<double> empty;
  AdapterContext<double> actx;
  Mat<double> dm;
  CHECK_THROWS_WITH(transformer_memory_backward(tcfg, tp, empty, &dm, actx, ws),
                    Catch::Contains("memory was prepared for 0 layers, model has 2"));

  // an empty prediction has no mean (was 0 / 0 = NaN); negative mask sizes
  const Mat<double> none(0, 3);
  CHECK_THROWS_WITH(mse_loss<double>(none, none, Vec<double>::Ones(1), nullptr, nullptr), Catch::Contains("empty"));
  CHECK_THROWS_AS(make_causal_mask(-1), Error);
  CHECK_THROWS_AS(make_full_mask(2, -3), Error);
  CHECK(make_causal_mask(0).size() == 0);
}
