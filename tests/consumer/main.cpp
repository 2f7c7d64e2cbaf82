// A downstream program built against the installed package: a dual-LoRA layer's forward and
// backward with its gate, one AdamW step, and an lvla::Error on a bad shape.
#include <lvla/lvla.hpp>

#include <iostream>

int main() {
  using namespace lvla;
  ParamStore<float> store;
  store.add_group("backbone", {0.0, 0.0, /*frozen=*/true});
  Linear<float> proj;
  linear_register(store, "backbone", "proj", 8, 6, true, proj);
  AdapterConfig cfg;
  cfg.kind = AdapterKind::DualLora;
  cfg.lora.rank = 2;
  cfg.context_dim = 4;
  AdapterSet<float> adapters(cfg);
  adapters.attach(proj, "proj", 8, 6);
  adapters.register_params(store);
  store.finalize();
  Rng rng(7);
  linear_init(proj.w, rng);
  adapters.init(rng);
  for (const std::string& g : adapters.groups()) rng.fill_normal(store.group(g).value, 0.3);

  Mat<float> context(2, 4), x(6, 8), y(6, 6), dx = Mat<float>::Zero(6, 8);
  rng.fill_normal(context);
  rng.fill_normal(x);
  std::vector<unsigned char> replay = {0, 1};
  AdapterContext<float> ctx{&context, 3, &replay};
  LinearCache<float> cache;
  GemmWorkspace<float> ws;
  AdapterSetCache<float> acache;
  store.zero_grad();
  adapters.forward_begin(ctx, acache);
  linear_forward(proj, x, y, cache, ctx, ws);
  linear_backward(proj, x, y, &dx, cache, ctx, ws);
  adapters.backward_end(acache);
  const Vec<float> before = store.group("lora_long").value;
  AdamW<float>(store).step(store);
  const bool moved = (store.group("lora_long").value - before).norm() > 0;
  const bool gate_grad = store.group("gate").grad.norm() > 0;
  try {
    check_shape("consumer: x", x.rows(), x.cols(), 6, 9);
    return 1;
  } catch (const Error& e) {
    std::cout << "lvla consumer ok: dual LoRA forward/backward, AdamW step (long-term pathway "
              << (moved ? "moved" : "DID NOT MOVE") << ", gate gradient " << (gate_grad ? "non-zero" : "ZERO")
              << "); " << e.what() << "\n";
  }
  return moved && gate_grad ? 0 : 1;
}
