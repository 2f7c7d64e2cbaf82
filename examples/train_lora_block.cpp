// Trains LoRA adapters on a frozen transformer block so that it matches a "new task": a copy of
// the block whose attention and MLP weights were moved by hidden low-rank changes. Only the
// adapters learn (the frozen weights never change, which the program checks at the end), and
// the loss on held-out inputs falls as it goes. The smallest end-to-end use of lvla's nn, lora
// and optim modules; `--adapter dual_lora` trains the dual-timescale adapters instead.
#include <CLI/CLI.hpp>

#include <chrono>
#include <cstdio>
#include <iostream>

#include "lvla/lora/lora.hpp"
#include "lvla/lvla.hpp"

using namespace lvla;

namespace {

struct Options {
  int steps = 300;
  int batch = 16;
  int tokens = 16;
  int width = 64;
  int rank = 8;
  double lr = 3e-3;
  std::uint64_t seed = 1;
  std::string adapter = "lora";
  int log_every = 25;
};

// A frozen block registered in its own store.
struct FrozenBlock {
  BlockConfig cfg;
  ParamStore<float> store;
  BlockParams<float> p;
  FrozenBlock(const BlockConfig& c) : cfg(c) {
    store.add_group("backbone", {0.0, 0.0, true});
    block_register(store, "backbone", "block", cfg, p);
  }
};

}  // namespace

int main(int argc, char** argv) {
  Options o;
  CLI::App app{"Train LoRA adapters on a frozen transformer block (synthetic task)"};
  app.add_option("--steps", o.steps, "training steps")->check(CLI::PositiveNumber);
  app.add_option("--batch", o.batch, "samples per step")->check(CLI::PositiveNumber);
  app.add_option("--tokens", o.tokens, "tokens per sample")->check(CLI::PositiveNumber);
  app.add_option("--width", o.width, "model width (multiple of 16)")->check(CLI::PositiveNumber);
  app.add_option("--rank", o.rank, "LoRA rank")->check(CLI::PositiveNumber);
  app.add_option("--lr", o.lr, "learning rate of the adapters")->check(CLI::PositiveNumber);
  app.add_option("--seed", o.seed, "random seed");
  app.add_option("--adapter", o.adapter, "lora or dual_lora")->check(CLI::IsMember({"lora", "dual_lora"}));
  app.add_option("--log-every", o.log_every, "print the loss every N steps")->check(CLI::PositiveNumber);
  CLI11_PARSE(app, argc, argv);

  try {
    Rng rng(o.seed);
    BlockConfig cfg;
    cfg.dim = o.width;
    cfg.heads = 4;
    cfg.mlp_hidden = 2 * o.width;
    cfg.mlp = MlpKind::GeGLU;
    cfg.validate("train_lora_block");

    // The student: a frozen block plus adapters on every linear.
    FrozenBlock student(cfg);
    AdapterConfig acfg;
    acfg.kind = adapter_kind_from_name(o.adapter);
    acfg.lora.rank = o.rank;
    acfg.lora.alpha = 2.0 * o.rank;
    acfg.context_dim = o.width;
    acfg.rates.lora = o.lr;
    acfg.rates.short_term = o.lr;
    acfg.rates.long_term = o.lr / 10;
    acfg.rates.gate = o.lr;
    AdapterSet<float> adapters(acfg);
    BlockParams<float>& sp = student.p;
    const Index c = cfg.dim, h = cfg.mlp_hidden;
    adapters.attach(sp.attn.q, "block.attn.q", c, c);
    adapters.attach(sp.attn.k, "block.attn.k", c, c);
    adapters.attach(sp.attn.v, "block.attn.v", c, c);
    adapters.attach(sp.attn.o, "block.attn.o", c, c);
    adapters.attach(sp.mlp.up, "block.mlp.up", c, h);
    adapters.attach(sp.mlp.gate, "block.mlp.gate", c, h);
    adapters.attach(sp.mlp.down, "block.mlp.down", h, c);
    adapters.register_params(student.store);
    student.store.finalize();
    block_init(cfg, sp, rng);
    block_set_trainable(sp, false);
    adapters.init(rng);
    const Vec<float> frozen_before = student.store.group("backbone").value;

    // The teacher ("new task"): the same block with hidden rank-2 changes of q, v and up.
    FrozenBlock teacher(cfg);
    teacher.store.finalize();
    teacher.store.group("backbone").value = frozen_before;
    for (MatMap<float>* w : {&teacher.p.attn.q.w.weight, &teacher.p.attn.v.w.weight, &teacher.p.mlp.up.w.weight}) {
      Mat<float> u(w->rows(), 2), v(2, w->cols());
      rng.fill_normal(u, 0.5 / std::sqrt(static_cast<double>(w->cols())));
      rng.fill_normal(v);
      *w += u * v;
    }

    const Index n = static_cast<Index>(o.batch) * o.tokens;
    Mat<float> x(n, c), target(n, c), y(n, c), dy(n, c), dx(n, c);
    Mat<float> x_val(n, c), target_val(n, c), context(o.batch, c);
    BlockCache<float> cs, ct;
    GemmWorkspace<float> ws;
    std::vector<unsigned char> current(static_cast<std::size_t>(o.batch), 0);
    AdapterContext<float> actx;
    actx.tokens_per_sample = o.tokens;
    actx.context = &context;
    actx.replay = &current;
    AdapterContext<float> none;
    AdapterSetCache<float> acache;  // the gate's alpha of the batch in flight
    auto make_batch = [&](Mat<float>& xb, Mat<float>& tb) {
      rng.fill_normal(xb);
      block_forward(cfg, teacher.p, xb, o.batch, nullptr, nullptr, nullptr, tb, ct, none, ws);
    };
    auto pool = [&](const Mat<float>& xb) {  // per-sample mean token: the gate's context
      for (Index b = 0; b < o.batch; ++b) context.row(b) = xb.middleRows(b * o.tokens, o.tokens).colwise().mean();
    };
    Vec<float> weights = Vec<float>::Constant(o.batch, 1.0f / static_cast<float>(o.batch));
    auto val_loss = [&] {
      pool(x_val);
      adapters.forward_begin(actx, acache);
      block_forward(cfg, sp, x_val, o.batch, nullptr, nullptr, nullptr, y, cs, actx, ws);
      return mse_loss<float>(y, target_val, weights, nullptr, nullptr);
    };
    make_batch(x_val, target_val);

    AdamW<float> opt(student.store);
    const LrSchedule sched = LrSchedule::cosine(o.steps / 10, o.steps, 0.1);
    const AdapterParamCounts counts = adapters.param_counts(student.store);
    std::printf("train_lora_block: width %d, %d tokens x %d samples, %s rank %d, %ld trainable / %ld frozen parameters\n",
                o.width, o.tokens, o.batch, o.adapter.c_str(), o.rank, static_cast<long>(counts.total()),
                static_cast<long>(student.store.count("backbone")));
    const float initial = val_loss();
    std::printf("step %5d  validation loss %.6f\n", 0, initial);
    const auto t0 = std::chrono::steady_clock::now();
    float last = initial;
    for (int step = 1; step <= o.steps; ++step) {
      make_batch(x, target);
      pool(x);
      student.store.zero_grad();
      adapters.forward_begin(actx, acache);
      block_forward(cfg, sp, x, o.batch, nullptr, nullptr, nullptr, y, cs, actx, ws);
      const float loss = mse_loss<float>(y, target, weights, nullptr, &dy);
      dx.setZero();
      block_backward(cfg, sp, x, cs, nullptr, dy, dx, actx, ws);
      adapters.backward_end(acache);
      clip_grad_norm(student.store, 1.0);
      opt.step(student.store, sched.factor(step));
      if (step % o.log_every == 0 || step == o.steps) {
        last = val_loss();
        const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        std::printf("step %5d  train loss %.6f  validation loss %.6f  (%.1f s, ETA %.1f s)\n", step, loss, last,
                    secs, secs / step * (o.steps - step));
        std::fflush(stdout);
      }
    }
    const bool untouched = (student.store.group("backbone").value - frozen_before).norm() == 0.0f;
    std::printf("validation loss %.6f -> %.6f (%.1f%% of the start); frozen weights %s\n", initial, last,
                100.0 * last / initial, untouched ? "unchanged" : "CHANGED");
    return untouched && last < initial ? 0 : 1;
  } catch (const Error& e) {
    std::cerr << "train_lora_block: " << e.what() << "\n";
    return 2;
  }
}
