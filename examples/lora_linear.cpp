// A LoRA adapter on a frozen linear layer: the README's first program, with checks. One forward,
// backward and AdamW step; the frozen W0 never moves, a fresh adapter (B = 0) is a no-op, and
// merging the trained adapter into W0 gives the same output as the unmerged pass.
#include <cstdio>

#include "lvla/lvla.hpp"

using namespace lvla;

int main() {
  try {
    ParamStore<float> store;
    store.add_group("backbone", {0.0, 0.0, /*frozen=*/true});
    Linear<float> proj;  // the frozen W0 (32, 64) and bias
    linear_register(store, "backbone", "proj", 64, 32, /*bias=*/true, proj);
    AdapterConfig cfg;
    cfg.kind = AdapterKind::Lora;
    cfg.lora.rank = 8;  // y = x W0^T + b + (alpha / r) x A^T B^T
    cfg.rates.lora = 1e-2;
    AdapterSet<float> adapters(cfg);
    adapters.attach(proj, "proj", 64, 32);
    adapters.register_params(store);
    store.finalize();
    Rng rng(0);
    linear_init(proj.w, rng);
    adapters.init(rng);
    const Mat<float> w0 = proj.w.weight;

    Mat<float> x(4, 64), y(4, 32), y0(4, 32), dx = Mat<float>::Zero(4, 64);
    rng.fill_normal(x);
    LinearCache<float> cache;
    AdapterContext<float> ctx;
    GemmWorkspace<float> ws;
    linear_forward(proj.w, x, y0, ws);  // the frozen layer alone
    linear_forward(proj, x, y, cache, ctx, ws);
    std::printf("fresh adapter: max |y - y_W0| = %.3g (B = 0: a no-op)\n", (y - y0).cwiseAbs().maxCoeff());
    linear_backward(proj, x, y, &dx, cache, ctx, ws);  // dL/dy = y for L = |y|^2 / 2
    AdamW<float>(store).step(store);
    const AdapterParamCounts counts = adapters.param_counts(store);
    std::printf("one AdamW step: %ld trainable LoRA scalars; W0 %s\n", static_cast<long>(counts.lora),
                proj.w.weight == w0 ? "unchanged" : "CHANGED");

    linear_forward(proj, x, y, cache, ctx, ws);  // adapted output after the step
    adapters.merge_all();                         // W0 + (alpha / r) B A, for deployment
    Mat<float> y_merged(4, 32);
    linear_forward(proj.w, x, y_merged, ws);
    adapters.unmerge_all();
    const float gap = (y - y_merged).cwiseAbs().maxCoeff();
    std::printf("merged vs unmerged: max |difference| = %.3g; unmerge restores W0 %s\n", gap,
                proj.w.weight == w0 ? "exactly" : "NOT exactly");
    return (proj.w.weight == w0 && gap < 1e-4f && (y - y0).norm() > 0) ? 0 : 1;
  } catch (const Error& e) {
    std::fprintf(stderr, "lora_linear: %s\n", e.what());
    return 2;
  }
}
