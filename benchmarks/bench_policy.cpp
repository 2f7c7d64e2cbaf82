// The single-forward-pass cost of the pi0-style policy (VlaPolicy, float, one thread) for the
// default PolicyConfig: 64x64 RGB, patch 8 (64 image + 16 text tokens), width 128, 4 prefix +
// 4 decoder layers, 4 heads, GeGLU 256, horizon 8, 7-D actions, 10 flow-matching steps.
//
// For each adapter kind (none = frozen backbone alone, single LoRA r=16 alpha=16, dual gated LoRA
// r=16) it times: the prefix encoder alone (encode_prefix); one denoising step of the suffix
// against the cached prefix keys/values (denoise_step after begin_sampling); a whole action chunk
// (act: prefix, gate, decoder memory and 10 steps), also with merged sampling (the adapters
// folded into the decoder's weights once per observation); the chunks of 16 observations, batched
// (act_batch) and as 16 calls of act; and one training step at batch 32 (train_step: forward,
// weighted MSE, backward). "none+backbone" is the training step of the kind-none model with the
// backbone trainable (full fine-tuning).
//
// FLOPs are counted analytically (PolicyFlops below): 2 m n k per matrix product of every linear,
// LoRA factor, attention score and attention-weighted sum, masked entries included (the products
// compute them); norms, softmax, activations, rotary, the time embedding and copies are not
// counted. A backward counts only the products the gradients need (dL/dx where something upstream
// learns, dL/dW of trainable weights), the same count for any implementation, so GFLOP/s compare
// implementations on equal work. At exit it prints median CPU times, GFLOP/s and the derived
// prefix share of act (act - 10 x step), the throughput ratio of act_batch of 16 over 16 calls
// of act, and checks the 5 ms target for a whole chunk.
#include <benchmark/benchmark.h>

#include <cstdio>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "lvla/policy/policy.hpp"

using namespace lvla;

namespace {

using S = float;

// ---- the FLOP model ---------------------------------------------------------------------------

/// Analytic FLOP counts of VlaPolicy's passes (see the file comment for what is counted).
struct PolicyFlops {
  PolicyConfig c;
  AdapterKind kind = AdapterKind::None;
  bool backbone = false;  // backbone trainable (full fine-tuning)

  double lin(double n, double in, double out) const { return 2.0 * n * in * out; }
  double rank() const { return static_cast<double>(c.adapter.lora.rank); }
  bool adapted() const { return kind != AdapterKind::None; }
  // forward of the adapter on an (n, in) -> (n, out) linear: u = x A^T, y += g u B^T per pathway
  double adapter_fwd(double n, double in, double out) const {
    const double paths = kind == AdapterKind::Lora ? 1 : kind == AdapterKind::DualLora ? 2 : 0;
    return paths * 2.0 * n * rank() * (in + out);
  }
  // backward of a linear (and its adapter when `ad`): dx if need_dx, dW if the base is trainable;
  // per pathway du = dy B, and dB, dA when the pathway learns (dual: with no replay sample in the
  // batch only the short-term pathway learns, eq. 4), dx += du A when need_dx
  double lin_bwd(double n, double in, double out, bool ad, bool need_dx) const {
    double f = need_dx ? lin(n, in, out) : 0.0;
    if (backbone && !ad) f += lin(n, in, out);
    if (ad && adapted()) {
      const int paths = kind == AdapterKind::Lora ? 1 : 2;
      for (int p = 0; p < paths; ++p) {
        f += 2.0 * n * out * rank();                      // du
        if (p == 0) f += 2.0 * n * rank() * (in + out);   // dB, dA (learning pathway)
        if (need_dx) f += 2.0 * n * rank() * in;          // dx
      }
    }
    return f;
  }
  double tp() const { return static_cast<double>(c.prefix_tokens()); }
  double ts() const { return static_cast<double>(c.suffix_tokens()); }
  double w() const { return static_cast<double>(c.width); }
  double hid() const { return static_cast<double>(c.mlp_hidden); }

  /// E_pre on n samples (adapters bypassed; adapt_prefix is off in the benchmarked configs).
  double prefix_fwd(double n) const {
    const double ti = static_cast<double>(c.image_tokens()), rows = n * tp();
    double f = lin(n * ti, static_cast<double>(c.patch_features()), w());
    const double layer = 4 * lin(rows, w(), w()) + 2 * 2.0 * n * tp() * tp() * w() + 2 * lin(rows, w(), hid()) +
                         lin(rows, hid(), w());
    return f + static_cast<double>(c.prefix_layers) * layer;
  }
  double prefix_bwd(double n) const {
    if (!backbone) return 0.0;
    const double ti = static_cast<double>(c.image_tokens()), rows = n * tp();
    const double layer = 4 * lin_bwd(rows, w(), w(), false, true) + 8.0 * n * tp() * tp() * w() +
                         2 * lin_bwd(rows, w(), hid(), false, true) + lin_bwd(rows, hid(), w(), false, true);
    return static_cast<double>(c.prefix_layers) * layer + lin(n * ti, static_cast<double>(c.patch_features()), w());
  }
  /// The shared gate of dual LoRA on b contexts.
  double gate_fwd(double b) const {
    if (kind != AdapterKind::DualLora) return 0.0;
    const double layers = 7.0 * static_cast<double>(c.decoder_layers) + 2.0;
    return 2.0 * b * (w() * static_cast<double>(c.adapter.gate_projection_dim) +
                      static_cast<double>(c.adapter.gate_projection_dim) * layers);
  }
  /// Decoder memory: per layer k and v of the b prefixes.
  double memory_fwd(double b) const {
    const double rows = b * tp();
    return static_cast<double>(c.decoder_layers) * 2 * (lin(rows, w(), w()) + adapter_fwd(rows, w(), w()));
  }
  double memory_bwd(double b) const {
    const double rows = b * tp();
    return static_cast<double>(c.decoder_layers) * 2 * lin_bwd(rows, w(), w(), true, backbone);
  }
  /// One pass of E_suf and D on b samples (state projection only when the state changed).
  double decode_fwd(double b, bool with_state) const {
    const double h = static_cast<double>(c.horizon), a = static_cast<double>(c.action_dim);
    const double bh = b * h, n = b * ts(), tk = tp() + ts();
    double f = with_state ? lin(b, static_cast<double>(c.state_dim), w()) : 0.0;
    f += lin(bh, a, w());
    f += lin(bh, 2 * w(), w()) + adapter_fwd(bh, 2 * w(), w()) + lin(bh, w(), w()) + adapter_fwd(bh, w(), w());
    const double layer = 4 * (lin(n, w(), w()) + adapter_fwd(n, w(), w())) + 2 * 2.0 * b * ts() * tk * w() +
                         2 * (lin(n, w(), hid()) + adapter_fwd(n, w(), hid())) + lin(n, hid(), w()) +
                         adapter_fwd(n, hid(), w());
    f += static_cast<double>(c.decoder_layers) * layer;
    return f + lin(bh, w(), a);
  }
  double decode_bwd(double b) const {
    const double h = static_cast<double>(c.horizon), a = static_cast<double>(c.action_dim);
    const double bh = b * h, n = b * ts(), tk = tp() + ts();
    double f = lin_bwd(bh, w(), a, false, true);
    const double layer = lin_bwd(n, hid(), w(), true, true) + 2 * lin_bwd(n, w(), hid(), true, true) +
                         4 * lin_bwd(n, w(), w(), true, true) + 8.0 * b * ts() * tk * w();
    f += static_cast<double>(c.decoder_layers) * layer;
    f += lin_bwd(bh, w(), w(), true, true) + lin_bwd(bh, 2 * w(), w(), true, backbone);
    f += lin_bwd(bh, a, w(), false, false) + lin_bwd(b, static_cast<double>(c.state_dim), w(), false, false);
    return f;
  }
  /// act(): prefix, gate, memory, then `steps` decoder passes.
  double act(int steps) const {
    return prefix_fwd(1) + gate_fwd(1) + memory_fwd(1) + decode_fwd(1, true) + (steps - 1) * decode_fwd(1, false);
  }
  /// train_step() at batch b: the forward, and the backward the trainable parameters need.
  double train(double b) const {
    const double fwd = prefix_fwd(b) + gate_fwd(b) + memory_fwd(b) + decode_fwd(b, true);
    if (!adapted() && !backbone) return fwd;  // nothing learns: no backward is needed
    return fwd + decode_bwd(b) + memory_bwd(b) + prefix_bwd(b) + 2 * gate_fwd(b);
  }
};

// ---- the models and inputs ------------------------------------------------------------------

const std::vector<std::string>& instructions() {
  static const std::vector<std::string> t = {
      "pick up the red block and place it in the basket", "open the top drawer of the cabinet",
      "put the bowl on the plate", "turn on the stove", "push the blue cube to the left"};
  return t;
}

// Variant index: 0 none, 1 lora, 2 dual_lora, 3 none with a trainable backbone.
constexpr int kVariants = 4;
const char* variant_name(int v) {
  static const char* names[kVariants] = {"none", "lora", "dual_lora", "none+backbone"};
  return names[v];
}
AdapterKind variant_kind(int v) {
  return v == 1 ? AdapterKind::Lora : v == 2 ? AdapterKind::DualLora : AdapterKind::None;
}

PolicyConfig variant_config(int v, int steps = 10) {
  PolicyConfig c;
  c.adapter.kind = variant_kind(v);
  c.adapter.lora.rank = 16;
  c.adapter.lora.alpha = 16.0;
  c.scheduler.inference_steps = steps;
  return c;
}

/// One variant's policy, a batch-1 observation, 16 observations and a batch-32 training batch.
struct Bench {
  int variant;
  WordTokenizer tok = WordTokenizer::build(instructions());
  std::unique_ptr<VlaPolicy<S>> policy;
  std::vector<std::vector<std::uint8_t>> images;  // 32 images, (S, S, 3) bytes each
  std::vector<PolicySample<S>> batch;             // 32 raw training samples
  Vec<S> weights, state;
  TextTokens text;
  PolicyWorkspace<S> ws_act, ws_step, ws_train, ws_prefix, ws_batch;
  std::vector<PolicySample<S>> observations;  // the first 16 training samples, for the batched act
  std::vector<PolicySample<S>> batch64;       // 64 training samples, for the threads' ratio
  Vec<S> weights64;
  PolicyWorkspace<S> ws_step16, ws_train64;
  PolicyFlops flops;

  explicit Bench(int v) : variant(v) {
    policy = std::make_unique<VlaPolicy<S>>(variant_config(v), tok, 7);
    Rng rng(11);
    const PolicyConfig& c = policy->config();
    Mat<S> states(256, c.state_dim), actions(256, c.action_dim);
    rng.fill_normal(states);
    rng.fill_normal(actions);
    policy->fit_normalizers(states, actions);
    if (v == 3) policy->set_backbone_trainable(true);
    const Index bytes = c.cameras * c.image_size * c.image_size * 3;
    for (int i = 0; i < 32; ++i) {
      std::vector<std::uint8_t> img(static_cast<std::size_t>(bytes));
      for (std::uint8_t& b : img) b = static_cast<std::uint8_t>(rng.uniform_int(256));
      images.push_back(std::move(img));
    }
    for (int i = 0; i < 32; ++i) {
      PolicySample<S> s;
      s.images = images[static_cast<std::size_t>(i)].data();
      s.text = policy->encode_text(instructions()[static_cast<std::size_t>(i) % instructions().size()]);
      s.state.resize(c.state_dim);
      rng.fill_normal(s.state);
      s.actions.resize(c.horizon, c.action_dim);
      rng.fill_normal(s.actions);
      batch.push_back(std::move(s));
    }
    weights = Vec<S>::Ones(32);
    text = batch[0].text;
    state = batch[0].state;
    flops = PolicyFlops{policy->config(), variant_kind(v), v == 3};
    observations.assign(batch.begin(), batch.begin() + 16);
    batch64 = batch;
    batch64.insert(batch64.end(), batch.begin(), batch.end());  // 32 + 32 samples (the learner's batch)
    weights64 = Vec<S>::Ones(64);
    // warm every workspace, and prepare the sampling the single steps decode against
    Rng warm(3);
    policy->act(images[0].data(), text, state, warm, ws_act);
    std::vector<Rng> gens(16, Rng(4));
    std::vector<Rng*> ptrs;
    for (Rng& g : gens) ptrs.push_back(&g);
    policy->act_batch(observations, ptrs, ws_batch);
    policy->begin_sampling({batch[0]}, ws_step);
    policy->begin_sampling(observations, ws_step16);
    policy->train_step(batch64, weights64, warm, ws_train64);
    policy->train_step(batch, weights, warm, ws_train);
  }
};

Bench& bench(int v) {
  static std::unique_ptr<Bench> all[kVariants];
  if (!all[v]) all[v] = std::make_unique<Bench>(v);
  return *all[v];
}

void set_flops(benchmark::State& state, double flops) {
  state.counters["FLOPS"] = benchmark::Counter(flops, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["MFLOP"] = benchmark::Counter(flops * 1e-6);
  state.SetLabel(variant_name(static_cast<int>(state.range(0))));
}

// ---- the benchmarks ---------------------------------------------------------------------------

void BM_PrefixEncode(benchmark::State& state) {
  Bench& b = bench(static_cast<int>(state.range(0)));
  Mat<S> h;
  Mask valid;
  TransformerCache<S> cache;
  for (auto _ : state) {
    b.policy->encode_prefix({b.images[0].data()}, {&b.text}, h, valid, cache, b.ws_prefix, true);
    benchmark::DoNotOptimize(h.data());
  }
  set_flops(state, b.flops.prefix_fwd(1));
}

void BM_DenoiseStep(benchmark::State& state) {
  Bench& b = bench(static_cast<int>(state.range(0)));
  const PolicyConfig& c = b.policy->config();
  Mat<S> noise(c.horizon, c.action_dim), x;
  Rng rng(5);
  rng.fill_normal(noise);
  const std::vector<Rng*> gens{&rng};
  for (auto _ : state) {
    x = noise;
    b.policy->denoise_step(x, 0, gens, b.ws_step);
    benchmark::DoNotOptimize(x.data());
  }
  set_flops(state, b.flops.decode_fwd(1, false));
}

void BM_Act(benchmark::State& state) {
  Bench& b = bench(static_cast<int>(state.range(0)));
  Rng rng(5);
  for (auto _ : state) {
    Mat<S> chunk = b.policy->act(b.images[0].data(), b.text, b.state, rng, b.ws_act);
    benchmark::DoNotOptimize(chunk.data());
  }
  set_flops(state, b.flops.act(b.policy->config().scheduler.inference_steps));
}

// act with merged sampling (VlaPolicy::set_merged_sampling): the adapters folded into the
// decoder's weights once per observation
void BM_ActMerged(benchmark::State& state) {
  Bench& b = bench(static_cast<int>(state.range(0)));
  Rng rng(5);
  b.policy->set_merged_sampling(true);
  for (auto _ : state) {
    Mat<S> chunk = b.policy->act(b.images[0].data(), b.text, b.state, rng, b.ws_act);
    benchmark::DoNotOptimize(chunk.data());
  }
  b.policy->set_merged_sampling(false);
  set_flops(state, b.flops.act(b.policy->config().scheduler.inference_steps));
}

void BM_DenoiseStep16(benchmark::State& state) {
  Bench& b = bench(static_cast<int>(state.range(0)));
  const PolicyConfig& c = b.policy->config();
  Mat<S> noise(16 * c.horizon, c.action_dim), x;
  std::vector<Rng> gens(16, Rng(5));
  std::vector<Rng*> ptrs;
  for (Rng& g : gens) ptrs.push_back(&g);
  Rng(6).fill_normal(noise);
  for (auto _ : state) {
    x = noise;
    b.policy->denoise_step(x, 0, ptrs, b.ws_step16);
    benchmark::DoNotOptimize(x.data());
  }
  set_flops(state, 16 * b.flops.decode_fwd(1, false));
}

// One training step at batch 64 (32 current + 32 replay, as the learner's) on `threads` threads.
void train64(benchmark::State& state, int threads) {
  Bench& b = bench(static_cast<int>(state.range(0)));
  Rng rng(5);
  set_num_threads(threads);
  for (auto _ : state) {
    S loss = b.policy->train_step(b.batch64, b.weights64, rng, b.ws_train64);
    benchmark::DoNotOptimize(loss);
  }
  set_num_threads(1);
  set_flops(state, b.flops.train(64));
}
void BM_TrainStep64(benchmark::State& state) { train64(state, 1); }
void BM_TrainStep64x2(benchmark::State& state) { train64(state, 2); }

// This core's single-precision FMA peak: 16 independent accumulator vectors of fused
// multiply-adds (no memory traffic), 2 FLOPs per lane.
void BM_FmaPeak(benchmark::State& state) {
  using P = Eigen::Array<float, 16, 1>;
  P acc[16];
  const P a = P::Constant(1.0000001f), c = P::Constant(1e-7f);
  for (P& x : acc) x = P::Constant(1.0f);
  const int reps = 4096;
  for (auto _ : state) {
    for (int r = 0; r < reps; ++r)
      for (P& x : acc) x = x * a + c;
    benchmark::DoNotOptimize(acc);
  }
  state.counters["FLOPS"] = benchmark::Counter(2.0 * 16 * 16 * reps, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["MFLOP"] = benchmark::Counter(2.0 * 16 * 16 * reps * 1e-6);
  state.SetLabel("peak");
}

void BM_ActBatch16(benchmark::State& state) {
  Bench& b = bench(static_cast<int>(state.range(0)));
  std::vector<Rng> gens;
  for (int i = 0; i < 16; ++i) gens.emplace_back(5 + i);
  std::vector<Rng*> ptrs;
  for (Rng& g : gens) ptrs.push_back(&g);
  for (auto _ : state) {
    std::vector<Mat<S>> chunks = b.policy->act_batch(b.observations, ptrs, b.ws_batch);
    benchmark::DoNotOptimize(chunks.data());
  }
  set_flops(state, 16 * b.flops.act(b.policy->config().scheduler.inference_steps));
}

void BM_Act16Single(benchmark::State& state) {
  Bench& b = bench(static_cast<int>(state.range(0)));
  std::vector<Rng> gens;
  for (int i = 0; i < 16; ++i) gens.emplace_back(5 + i);
  for (auto _ : state) {
    for (int i = 0; i < 16; ++i) {
      const PolicySample<S>& o = b.observations[static_cast<std::size_t>(i)];
      Mat<S> chunk = b.policy->act(o.images, o.text, o.state, gens[static_cast<std::size_t>(i)], b.ws_act);
      benchmark::DoNotOptimize(chunk.data());
    }
  }
  set_flops(state, 16 * b.flops.act(b.policy->config().scheduler.inference_steps));
}

void BM_TrainStep(benchmark::State& state) {
  Bench& b = bench(static_cast<int>(state.range(0)));
  Rng rng(5);
  for (auto _ : state) {
    S loss = b.policy->train_step(b.batch, b.weights, rng, b.ws_train);
    benchmark::DoNotOptimize(loss);
  }
  set_flops(state, b.flops.train(32));
}

// ---- the summary ------------------------------------------------------------------------------

/// Console output as usual, plus the table of medians (CPU time) at exit.
class PolicyReporter : public benchmark::ConsoleReporter {
 public:
  void ReportRuns(const std::vector<Run>& runs) override {
    ConsoleReporter::ReportRuns(runs);
    for (const Run& run : runs) {
      const bool median = run.run_type == Run::RT_Aggregate && run.aggregate_name == "median";
      if (run.run_type == Run::RT_Aggregate && !median) continue;
      const std::string name = run.run_name.function_name;
      Entry& e = times_[run.report_label][name];
      if (median || !e.from_median) {
        // CPU time of the benchmark's thread, except for the threads' ratio: wall time there
        e.us = name.rfind("BM_TrainStep64", 0) == 0 ? run.GetAdjustedRealTime() : run.GetAdjustedCPUTime();
        e.mflop = run.counters.count("MFLOP") ? static_cast<double>(run.counters.at("MFLOP")) : 0.0;
        e.from_median = median;
      }
    }
  }
  void Finalize() override {
    ConsoleReporter::Finalize();
    std::printf("\nPolicy, default config, one thread (median CPU time in us; GFLOP/s from the analytic count)\n");
    std::printf("%-14s | %-20s | %-20s | %-20s | %-20s | %s\n", "adapters", "prefix encode", "denoise step",
                "act (10 steps)", "train step B=32", "act - 10 x step");
    for (int v = 0; v < kVariants; ++v) {
      auto it = times_.find(variant_name(v));
      if (it == times_.end()) continue;
      std::printf("%-14s", variant_name(v));
      for (const char* fn : {"BM_PrefixEncode", "BM_DenoiseStep", "BM_Act", "BM_TrainStep"}) {
        auto e = it->second.find(fn);
        if (e == it->second.end())
          std::printf(" | %-20s", "-");
        else
          std::printf(" | %9.1f (%5.2f GF/s)", e->second.us, e->second.mflop * 1e-3 / (e->second.us * 1e-6));
      }
      auto act = it->second.find("BM_Act"), step = it->second.find("BM_DenoiseStep");
      if (act != it->second.end() && step != it->second.end())
        std::printf(" | %9.1f", act->second.us - 10 * step->second.us);
      std::printf("\n");
    }
    double peak = 0;  // GFLOP/s
    if (times_.count("peak") && times_.at("peak").count("BM_FmaPeak")) {
      const Entry& e = times_.at("peak").at("BM_FmaPeak");
      peak = e.mflop * 1e-3 / (e.us * 1e-6);
      std::printf("FMA peak of this core (16 x 16-lane accumulators): %.1f GFLOP/s\n", peak);
    }
    for (int v = 0; v < kVariants; ++v) {
      auto it = times_.find(variant_name(v));
      if (it == times_.end()) continue;
      auto gf = [&](const char* fn) {
        const Entry& e = it->second.at(fn);
        return e.mflop * 1e-3 / (e.us * 1e-6);
      };
      if (peak > 0 && it->second.count("BM_PrefixEncode") && it->second.count("BM_DenoiseStep16"))
        std::printf("%s: prefix encode %.1f GFLOP/s (%.0f%% of peak), batch-16 denoise step %.1f GFLOP/s (%.0f%% of peak)\n",
                    variant_name(v), gf("BM_PrefixEncode"), 100 * gf("BM_PrefixEncode") / peak, gf("BM_DenoiseStep16"),
                    100 * gf("BM_DenoiseStep16") / peak);
      if (it->second.count("BM_TrainStep64") && it->second.count("BM_TrainStep64x2")) {
        const double one = it->second.at("BM_TrainStep64").us, two = it->second.at("BM_TrainStep64x2").us;
        std::printf("%s: training step B=32+32, 1 thread %.1f ms, 2 threads %.1f ms: %.2fx (target >= 1.7x) -> %s\n",
                    variant_name(v), one * 1e-3, two * 1e-3, one / two, one / two >= 1.7 ? "met" : "MISSED");
      }
    }
    for (int v = 0; v < 3; ++v) {
      auto it = times_.find(variant_name(v));
      if (it == times_.end() || !it->second.count("BM_ActBatch16") || !it->second.count("BM_Act16Single")) continue;
      const double batched = it->second.at("BM_ActBatch16").us, single = it->second.at("BM_Act16Single").us;
      std::printf("act of 16 observations (%s): batched %.2f ms, 16 calls %.2f ms: %.2fx throughput (target >= 4x) -> %s\n",
                  variant_name(v), batched * 1e-3, single * 1e-3, single / batched, single / batched >= 4.0 ? "met" : "MISSED");
    }
    for (int v = 0; v < 3; ++v) {
      auto it = times_.find(variant_name(v));
      if (it == times_.end() || !it->second.count("BM_Act")) continue;
      const double ms = it->second.at("BM_Act").us * 1e-3;
      std::printf("target: whole chunk (%s) <= 5 ms on one core: %.2f ms -> %s\n", variant_name(v), ms,
                  ms <= 5.0 ? "met" : "MISSED");
      if (v > 0 && it->second.count("BM_ActMerged")) {
        const double merged = it->second.at("BM_ActMerged").us * 1e-3;
        std::printf("target: whole chunk (%s), merged sampling, <= 3 ms on one core: %.2f ms (%.2fx the unmerged) -> %s\n",
                    variant_name(v), merged, ms / merged, merged <= 3.0 ? "met" : "MISSED");
      }
    }
  }

 private:
  struct Entry {
    double us = 0.0, mflop = 0.0;
    bool from_median = false;
  };
  std::map<std::string, std::map<std::string, Entry>> times_;  // variant -> benchmark -> entry
};

}  // namespace

// Registers every benchmark of one variant next to each other, so slow drifts of a shared, noisy
// machine hit a variant's passes alike.
void register_all() {
  using Fn = void (*)(benchmark::State&);
  const std::vector<std::pair<const char*, Fn>> passes = {{"BM_PrefixEncode", BM_PrefixEncode},
                                                          {"BM_DenoiseStep", BM_DenoiseStep},
                                                          {"BM_Act", BM_Act},
                                                          {"BM_ActMerged", BM_ActMerged},
                                                          {"BM_ActBatch16", BM_ActBatch16},
                                                          {"BM_Act16Single", BM_Act16Single},
                                                          {"BM_DenoiseStep16", BM_DenoiseStep16},
                                                          {"BM_TrainStep64", BM_TrainStep64},
                                                          {"BM_TrainStep64x2", BM_TrainStep64x2},
                                                          {"BM_TrainStep", BM_TrainStep}};
  for (int v = 0; v < kVariants; ++v)
    for (const auto& p : passes) {
      if (v == 3 && std::string(p.first).rfind("BM_TrainStep", 0) != 0) continue;  // inference equals "none"
      {
        auto* b = benchmark::RegisterBenchmark(p.first, p.second)->ArgName("adapters")->Arg(v)->Unit(benchmark::kMicrosecond);
        if (std::string(p.first).rfind("BM_TrainStep64", 0) == 0) b->UseRealTime();
      }
    }
}

int main(int argc, char** argv) {
  benchmark::RegisterBenchmark("BM_FmaPeak", BM_FmaPeak)->Unit(benchmark::kMicrosecond);
  register_all();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  PolicyReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();
  return 0;
}
