// The single-forward-pass cost of LoRA composition (float, one thread, one sample of t tokens).
//
// For widths d (a d x d layer), ranks r and token counts t it times: the frozen base; a single
// LoRA unmerged and merged; the dual gated LoRA fused into one rank-2r pass (ours); the same with
// both pathways' factors stacked in one (2r, in) / (out, 2r) buffer, the one-GEMM-per-side lower
// bound of the fused pass; the dual LoRA with the per-sample weight W_hat materialised; and two
// full forward passes (base + one pathway each) mixed at the output. A transformer block with dual
// gated LoRA on its seven linears (gate forward included) is timed against the frozen block. At
// exit it prints every variant's time and its ratio to the frozen base (medians when run with
// --benchmark_repetitions; CPU time, which preemption on a shared machine inflates less than wall
// time). Workspaces are warmed up, so the timed loops allocate nothing.
#include <benchmark/benchmark.h>

#include <cstdio>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "lvla/lora/lora.hpp"
#include "lvla/nn/block.hpp"

using namespace lvla;

namespace {

using S = float;
constexpr double kAlpha = 0.3;  // the sample's gate value in the layer benchmarks

/// One frozen d x d linear with every adapter variant's state, built once per benchmark.
struct LayerBench {
  Index d, r, t;
  ParamStore<S> store;
  Linear<S> lin;
  std::unique_ptr<LoraAdapter<S>> lora;
  std::unique_ptr<GateBank<S>> gate;
  std::unique_ptr<DualLoraAdapter<S>> dual;
  Mat<S> x, y, y2, context;
  Mat<S> a2, b2, u2;  // stacked (2r, d), (d, 2r) and (t, 2r) for the contiguous variant
  Mat<S> w_hat;       // (d, d)
  LinearCache<S> cache;
  AdapterContext<S> ctx;
  GemmWorkspace<S> ws;

  LayerBench(Index d_, Index r_, Index t_) : d(d_), r(r_), t(t_) {
    LoraConfig cfg;
    cfg.rank = r;
    cfg.alpha = 2.0 * r;
    store.add_group("backbone", {0.0, 0.0, true});
    store.add_group("lora");
    store.add_group("short");
    store.add_group("long");
    store.add_group("gate");
    linear_register(store, "backbone", "lin", d, d, false, lin);
    lin.trainable = false;
    lora = std::make_unique<LoraAdapter<S>>(d, d, cfg);
    lora->register_params(store, "lora", "lin");
    gate = std::make_unique<GateBank<S>>(GateConfig{16, 8, 1, kAlpha});
    gate->register_params(store, "gate");
    dual = std::make_unique<DualLoraAdapter<S>>(d, d, cfg, gate.get(), 0);
    dual->register_params(store, "short", "long", "lin");
    store.finalize();
    Rng rng(1);
    linear_init(lin.w, rng);
    for (const char* g : {"lora", "short", "long"}) rng.fill_normal(store.group(g).value, 0.05);
    gate->init(rng);
    context.resize(1, 16);
    rng.fill_normal(context);
    gate->forward(context);
    x.resize(t, d);
    rng.fill_normal(x);
    y.resize(t, d);
    y2.resize(t, d);
    a2.resize(2 * r, d);
    a2.topRows(r) = dual->short_term().a;
    a2.bottomRows(r) = dual->long_term().a;
    b2.resize(d, 2 * r);
    b2.leftCols(r) = dual->short_term().b;
    b2.rightCols(r) = dual->long_term().b;
    u2.resize(t, 2 * r);
    w_hat.resize(d, d);
    ctx.context = &context;
    ctx.tokens_per_sample = t;
  }
  S scale() const { return lora->scale(); }
};

template <class F>
void run_loop(benchmark::State& state, LayerBench& lb, F&& f) {
  f();  // warm the workspace and caches
  for (auto _ : state) {
    f();
    benchmark::DoNotOptimize(lb.y.data());
    benchmark::ClobberMemory();
  }
}

void BM_Frozen(benchmark::State& state) {
  LayerBench lb(state.range(0), state.range(1), state.range(2));
  lb.lin.adapter = nullptr;
  run_loop(state, lb, [&] { linear_forward(lb.lin, lb.x, lb.y, lb.cache, lb.ctx, lb.ws); });
}

void BM_LoraUnmerged(benchmark::State& state) {
  LayerBench lb(state.range(0), state.range(1), state.range(2));
  lb.lin.adapter = lb.lora.get();
  run_loop(state, lb, [&] { linear_forward(lb.lin, lb.x, lb.y, lb.cache, lb.ctx, lb.ws); });
}

void BM_LoraMerged(benchmark::State& state) {
  LayerBench lb(state.range(0), state.range(1), state.range(2));
  lb.lin.adapter = lb.lora.get();
  lb.lora->merge(lb.lin.w);
  run_loop(state, lb, [&] { linear_forward(lb.lin, lb.x, lb.y, lb.cache, lb.ctx, lb.ws); });
}

void BM_DualFused(benchmark::State& state) {
  LayerBench lb(state.range(0), state.range(1), state.range(2));
  lb.lin.adapter = lb.dual.get();
  run_loop(state, lb, [&] { linear_forward(lb.lin, lb.x, lb.y, lb.cache, lb.ctx, lb.ws); });
}

// Both pathways in one stacked buffer: u = x [A_sh; A_lg]^T, scale, y += g u [B_sh, B_lg]^T.
void BM_DualStacked(benchmark::State& state) {
  LayerBench lb(state.range(0), state.range(1), state.range(2));
  const Index r = lb.r;
  const S g = lb.scale();
  run_loop(state, lb, [&] {
    linear_forward(lb.lin.w, lb.x, lb.y, lb.ws);
    gemm(false, true, S(1), lb.x, lb.a2, S(0), lb.u2, lb.ws);
    lb.u2.leftCols(r) *= S(1 - kAlpha);
    lb.u2.rightCols(r) *= S(kAlpha);
    gemm(false, true, g, lb.u2, lb.b2, S(1), lb.y, lb.ws);
  });
}

// W_hat = W0 + g ((1 - a) B_sh A_sh + a B_lg A_lg), then y = x W_hat^T (one sample).
void BM_DualMaterialised(benchmark::State& state) {
  LayerBench lb(state.range(0), state.range(1), state.range(2));
  const S g = lb.scale();
  const LoraParams<S>& sh = lb.dual->short_term();
  const LoraParams<S>& lg = lb.dual->long_term();
  run_loop(state, lb, [&] {
    lb.w_hat = lb.lin.w.weight;
    gemm(false, false, S(g * (1 - kAlpha)), sh.b, sh.a, S(1), lb.w_hat, lb.ws);
    gemm(false, false, S(g * kAlpha), lg.b, lg.a, S(1), lb.w_hat, lb.ws);
    gemm(false, true, S(1), lb.x, lb.w_hat, S(0), lb.y, lb.ws);
  });
}

// y = (1 - a) (x W0^T + g x A_sh^T B_sh^T) + a (x W0^T + g x A_lg^T B_lg^T): two passes.
void BM_TwoPasses(benchmark::State& state) {
  LayerBench lb(state.range(0), state.range(1), state.range(2));
  const S g = lb.scale();
  Mat<S> u;
  run_loop(state, lb, [&] {
    linear_forward(lb.lin.w, lb.x, lb.y, lb.ws);
    lora_forward(lb.dual->short_term(), g, lb.x, lb.y, u, lb.ws);
    linear_forward(lb.lin.w, lb.x, lb.y2, lb.ws);
    lora_forward(lb.dual->long_term(), g, lb.x, lb.y2, u, lb.ws);
    lb.y = S(1 - kAlpha) * lb.y + S(kAlpha) * lb.y2;
  });
}

// ---- a whole block ----------------------------------------------------------------------------

void block_bench(benchmark::State& state, bool dual) {
  const Index d = state.range(0), r = state.range(1), t = state.range(2);
  BlockConfig bc;
  bc.dim = d;
  bc.heads = d / 64;
  bc.mlp_hidden = 4 * d;
  ParamStore<S> store;
  store.add_group("backbone", {0.0, 0.0, true});
  BlockParams<S> bp;
  block_register(store, "backbone", "blk", bc, bp);
  block_set_trainable(bp, false);
  AdapterConfig cfg;
  cfg.kind = dual ? AdapterKind::DualLora : AdapterKind::None;
  cfg.lora.rank = r;
  cfg.lora.alpha = 2.0 * r;
  cfg.context_dim = d;
  AdapterSet<S> set(cfg);
  const Index h = bc.mlp_hidden;
  set.attach(bp.attn.q, "q", d, d);
  set.attach(bp.attn.k, "k", d, d);
  set.attach(bp.attn.v, "v", d, d);
  set.attach(bp.attn.o, "o", d, d);
  set.attach(bp.mlp.up, "up", d, h);
  set.attach(bp.mlp.gate, "gate", d, h);
  set.attach(bp.mlp.down, "down", h, d);
  set.register_params(store);
  store.finalize();
  Rng rng(2);
  block_init(bc, bp, rng);
  set.init(rng);
  for (const std::string& g : set.groups()) rng.fill_normal(store.group(g).value, 0.05);
  Mat<S> context(1, d), x(t, d), y(t, d);
  rng.fill_normal(context);
  rng.fill_normal(x);
  AdapterContext<S> ctx{&context, t, nullptr};
  BlockCache<S> cache;
  GemmWorkspace<S> ws;
  AdapterSetCache<S> acache;
  auto step = [&] {
    set.forward_begin(ctx, acache);
    block_forward(bc, bp, x, 1, nullptr, nullptr, nullptr, y, cache, ctx, ws);
  };
  step();
  for (auto _ : state) {
    step();
    benchmark::DoNotOptimize(y.data());
    benchmark::ClobberMemory();
  }
}
void BM_BlockFrozen(benchmark::State& state) { block_bench(state, false); }
void BM_BlockDualFused(benchmark::State& state) { block_bench(state, true); }

// ---- the ratio table --------------------------------------------------------------------------

/// Console output as usual, plus the table of every variant's time and its ratio to the frozen
/// base at exit (median of the repetitions when there are any, else the single run).
class RatioReporter : public benchmark::ConsoleReporter {
 public:
  void ReportRuns(const std::vector<Run>& runs) override {
    ConsoleReporter::ReportRuns(runs);
    for (const Run& run : runs) {
      if (run.error_occurred) continue;
      const bool median = run.run_type == Run::RT_Aggregate && run.aggregate_name == "median";
      if (run.run_type == Run::RT_Aggregate && !median) continue;
      const std::string key = run.run_name.args;
      if (times_.find(key) == times_.end()) order_.push_back(key);
      Entry& e = times_[key][run.run_name.function_name];
      if (median || !e.from_median) {
        e.us = run.GetAdjustedCPUTime();
        e.from_median = median;
      }
    }
  }
  void Finalize() override {
    ConsoleReporter::Finalize();
    const char* layer[] = {"BM_LoraUnmerged", "BM_LoraMerged", "BM_DualFused", "BM_DualStacked",
                           "BM_DualMaterialised", "BM_TwoPasses"};
    std::printf("\nLoRA composition, one d x d layer (CPU time in us, ratio = time / frozen base)\n");
    std::printf("%-20s %9s | %-17s %-17s %-17s %-17s %-17s %-17s | %s\n", "size", "frozen", "lora",
                "lora merged", "dual fused", "dual stacked", "dual materialised", "two passes",
                "2pass/fused");
    for (const std::string& key : order_) {
      const auto& kv = *times_.find(key);
      auto base = kv.second.find("BM_Frozen");
      if (base == kv.second.end()) continue;
      const double b = base->second.us;
      std::printf("%-20s %9.2f |", kv.first.c_str(), b);
      for (const char* v : layer) {
        auto it = kv.second.find(v);
        if (it == kv.second.end())
          std::printf(" %-17s", "-");
        else
          std::printf(" %8.2f (%5.2fx)", it->second.us, it->second.us / b);
      }
      auto f = kv.second.find("BM_DualFused");
      auto two = kv.second.find("BM_TwoPasses");
      if (f != kv.second.end() && two != kv.second.end())
        std::printf(" | %5.2fx", two->second.us / f->second.us);
      std::printf("\n");
    }
    bool header = false;
    for (const std::string& key : order_) {
      const auto& kv = *times_.find(key);
      auto base = kv.second.find("BM_BlockFrozen");
      auto dual = kv.second.find("BM_BlockDualFused");
      if (base == kv.second.end() || dual == kv.second.end()) continue;
      if (!header)
        std::printf("\nTransformer block (heads d/64, GeGLU hidden 4d, gate forward included), "
                    "dual gated LoRA on all 7 linears\n");
      header = true;
      std::printf("%-20s frozen %9.2f us  dual fused %9.2f us  (%5.2fx)\n", kv.first.c_str(),
                  base->second.us, dual->second.us, dual->second.us / base->second.us);
    }
  }

 private:
  struct Entry {
    double us = 0.0;
    bool from_median = false;
  };
  std::map<std::string, std::map<std::string, Entry>> times_;  // args -> variant -> time
  std::vector<std::string> order_;                             // args in the order first run
};

}  // namespace

// Registers every variant of one size next to each other, so slow drifts of a shared, noisy
// machine hit a size's base and its variants alike (family-by-family order would not).
void register_all() {
  using Fn = void (*)(benchmark::State&);
  const std::vector<std::pair<const char*, Fn>> layer = {
      {"BM_Frozen", BM_Frozen},         {"BM_LoraUnmerged", BM_LoraUnmerged},
      {"BM_LoraMerged", BM_LoraMerged}, {"BM_DualFused", BM_DualFused},
      {"BM_DualStacked", BM_DualStacked}, {"BM_DualMaterialised", BM_DualMaterialised},
      {"BM_TwoPasses", BM_TwoPasses}};
  for (Index d : {128, 256, 512, 1024})
    for (Index r : {8, 16, 32})
      for (Index t : {1, 17, 80, 256})
        for (const auto& v : layer)
          benchmark::RegisterBenchmark(v.first, v.second)
              ->ArgNames({"d", "r", "t"})
              ->Args({d, r, t})
              ->Unit(benchmark::kMicrosecond);
  for (Index d : {256, 512, 1024})
    for (const auto& v : {std::make_pair("BM_BlockFrozen", BM_BlockFrozen),
                          std::make_pair("BM_BlockDualFused", BM_BlockDualFused)})
      benchmark::RegisterBenchmark(v.first, v.second)
          ->ArgNames({"d", "r", "t"})
          ->Args({d, 16, 80})
          ->Unit(benchmark::kMicrosecond);
}

int main(int argc, char** argv) {
  register_all();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  RatioReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();
  return 0;
}
