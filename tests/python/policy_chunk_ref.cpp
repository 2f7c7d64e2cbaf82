// The C++ side of tests/python/test_policy.py's bit-for-bit check: loads a policy checkpoint and
// prints the action chunks VlaPolicy::act (and act_batch) samples for fixed inputs, each float as
// the 8 hex digits of its bits. The pytest computes the same chunks through lvla.Policy and
// compares the bits. Usage: policy_chunk_ref CHECKPOINT
//   pattern: image byte k = (37 k + 11) mod 256, state_i = 0.1 (i + 1) - 0.5, Rng(123)
//   env:     the first observation of sim::Env("pick_up_red_cube") reset(7), Rng(5)
//   batch:   act_batch of both observations with Rng(123) and Rng(5)
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "lvla/eval/closed_loop.hpp"
#include "lvla/lvla.hpp"
#include "lvla/sim/sim.hpp"

using namespace lvla;

namespace {

void print_chunk(const char* name, const Mat<float>& m) {
  std::printf("%s %ld %ld", name, static_cast<long>(m.rows()), static_cast<long>(m.cols()));
  for (Index i = 0; i < m.size(); ++i) {
    std::uint32_t bits = 0;
    std::memcpy(&bits, m.data() + i, sizeof bits);
    std::printf(" %08x", static_cast<unsigned>(bits));
  }
  std::printf("\n");
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::cerr << "usage: policy_chunk_ref CHECKPOINT\n";
    return 2;
  }
  try {
    const std::string path = argv[1];
    const std::unique_ptr<VlaPolicy<float>> loaded = VlaPolicy<float>::from_checkpoint(path);
    VlaPolicy<float>& policy = *loaded;
    const PolicyConfig& pc = policy.config();
    PolicyWorkspace<float> ws;
    const std::string instruction = "put the red cube in the basket";
    std::vector<std::uint8_t> image(static_cast<std::size_t>(pc.cameras * pc.image_size * pc.image_size * 3));
    for (std::size_t k = 0; k < image.size(); ++k) image[k] = static_cast<std::uint8_t>((37 * k + 11) % 256);
    Vec<float> state(pc.state_dim);
    for (Index i = 0; i < pc.state_dim; ++i) state[i] = static_cast<float>(0.1 * static_cast<double>(i + 1) - 0.5);
    Rng rng(123);
    const Mat<float> a = policy.act(image.data(), policy.encode_text(instruction), state, rng, ws);
    print_chunk("pattern", a);

    sim::EnvOptions eo;
    eo.image_height = eo.image_width = static_cast<int>(pc.image_size);
    eo.wrist_camera = pc.cameras == 2;
    eo.state_layout = sim::state_layout_for_dim(static_cast<long>(pc.state_dim));
    sim::Env env("pick_up_red_cube", eo);
    const sim::Observation obs = env.reset(7);
    const std::vector<std::uint8_t> cams = eval::camera_images(obs);
    Rng rng_env(5);
    const Mat<float> b = policy.act(cams.data(), policy.encode_text(env.instruction()), obs.state_vector(), rng_env, ws);
    print_chunk("env", b);

    std::vector<PolicySample<float>> batch(2);
    batch[0].images = image.data();
    batch[0].text = policy.encode_text(instruction);
    batch[0].state = state;
    batch[1].images = cams.data();
    batch[1].text = policy.encode_text(env.instruction());
    batch[1].state = obs.state_vector();
    Rng r0(123), r1(5);
    const std::vector<Mat<float>> chunks = policy.act_batch(batch, {&r0, &r1}, ws);
    print_chunk("batch0", chunks[0]);
    print_chunk("batch1", chunks[1]);
    return 0;
  } catch (const Error& e) {
    std::cerr << "policy_chunk_ref: " << e.what() << "\n";
    return 1;
  }
}
