// Replays the committed fuzz corpus (tests/fuzz/corpus/<target>/*: seeds and every input a fuzzer
// ever found failing) through the harnesses, with any compiler: each file must load or give an
// lvla::Error; seed_* files must load and regress_* files (one known defect each) must be refused. `lvla_fuzz_corpus CORPUS_DIR` runs every target whose folder exists;
// `lvla_fuzz_corpus --seeds CORPUS_DIR` (re)writes the seed files (valid inputs) first.
#include <algorithm>
#include <cstdio>
#include <iostream>

#include "harnesses.hpp"

namespace {

std::vector<std::uint8_t> read_all(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<std::uint8_t>(std::istreambuf_iterator<char>(in), {});
}

// Valid inputs to start each fuzzer from.
void write_seeds(const std::string& root) {
  using namespace lvla;
  using lvla_fuzz::tiny_policy_config;
  using lvla_fuzz::tiny_vocab;
  auto dir = [&](const std::string& t) {
    std::filesystem::create_directories(root + "/" + t);
    return root + "/" + t + "/";
  };
  VlaPolicy<float> dual(tiny_policy_config(AdapterKind::DualLora), tiny_vocab(), 1);
  dual.save(dir("checkpoint") + "seed_dual.safetensors");
  VlaPolicy<float> lora(tiny_policy_config(AdapterKind::Lora), tiny_vocab(), 1);
  save_adapters(dir("adapters") + "seed_lora.safetensors", *lora.adapters(), lora.params());
  {
    lvla_fuzz::SmallModel m;
    save_params(dir("params") + "seed_params.safetensors", m.store);
    save_params(dir("safetensors") + "seed_params.safetensors", m.store, {{"k", "v"}}, Dtype::BF16);
  }
  write_file_atomic(dir("config") + "seed_config.json", tiny_policy_config(AdapterKind::DualLora).to_json().dump());
  write_file_atomic(dir("tokenizer") + "seed_vocab.json", tiny_vocab().to_json());
  {
    PolicyLearner<float> l(method_spec("er"), tiny_policy_config(AdapterKind::Lora), tiny_vocab(), LearnerConfig{});
    const std::string s = lvla_fuzz::scratch(".seed_state");
    l.save_state(s);
    std::filesystem::copy_file(s + "/learner.json", dir("learner_state") + "seed_learner.json",
                               std::filesystem::copy_options::overwrite_existing);
    std::filesystem::copy_file(s + "/manifest.json", dir("snapshot") + "seed_manifest.json",
                               std::filesystem::copy_options::overwrite_existing);
    std::filesystem::copy_file(s + "/replay.safetensors", dir("replay") + "seed_raw_empty.safetensors",
                               std::filesystem::copy_options::overwrite_existing);
    std::filesystem::remove_all(s);
  }
  {  // regression: raw replay images of another size than the policy's (once read past the buffer)
    ReservoirBuffer<RawSampleEntry<float>> b(4);
    RawSampleEntry<float> e;
    e.images = {make_rgb_image(16, 16)};
    e.instruction_ids = {2, 3, 0, 0};
    e.state = Vec<float>::Zero(3);
    e.actions = Mat<float>::Zero(2, 2);
    Rng rng(1);
    b.offer(e, rng);
    save_replay(dir("replay") + "regress_image_16x16_policy_8x8.safetensors", b);
  }
#ifdef LVLA_FUZZ_HAVE_SIM
  {  // regression: an array of strings where one string is expected (once written past a buffer)
    sim::DemoDataset ds;
    ds.instruction = "x";
    sim::Demo d;
    d.actions = Mat<double>::Zero(1, 7);
    ds.demos.push_back(d);
    const std::string path = dir("hdf5") + "regress_problem_info_array.hdf5";
    sim::write_demo_dataset(path, ds);
    const hid_t f = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    const hid_t data = H5Gopen2(f, "data", H5P_DEFAULT);
    H5Adelete(data, "problem_info");
    const hid_t st = H5Tcopy(H5T_C_S1);
    H5Tset_size(st, 64);
    const hsize_t n = 40;
    const hid_t sp = H5Screate_simple(1, &n, nullptr);
    const hid_t a = H5Acreate2(data, "problem_info", st, sp, H5P_DEFAULT, H5P_DEFAULT);
    std::vector<char> text(64 * n, 'a');
    H5Awrite(a, st, text.data());
    H5Aclose(a);
    H5Sclose(sp);
    H5Tclose(st);
    H5Gclose(data);
    H5Fclose(f);
  }
  {
    sim::DemoDataset ds;
    ds.instruction = "pick red cube";
    sim::Demo d;
    d.actions = Mat<double>::Zero(2, 7);
    d.lowdim["joint_states"] = Mat<double>::Ones(2, 7);
    sim::ImageSequence im;
    im.n = 2;
    im.height = im.width = 4;
    im.data.assign(2 * 4 * 4 * 3, 100);
    d.images["agentview_rgb"] = im;
    ds.demos.push_back(d);
    sim::write_demo_dataset(dir("hdf5") + "seed_demo.hdf5", ds);
  }
#endif
}

}  // namespace

int main(int argc, char** argv) {
  try {
    std::vector<std::string> args(argv + 1, argv + argc);
    const bool seeds = !args.empty() && args[0] == "--seeds";
    if (seeds) args.erase(args.begin());
    if (args.size() != 1) {
      std::cerr << "usage: lvla_fuzz_corpus [--seeds] CORPUS_DIR\n";
      return 2;
    }
    const std::string root = args[0];
    if (seeds) write_seeds(root);
    std::size_t files = 0, targets = 0;
    for (const auto& h : lvla_fuzz::harnesses()) {
      const std::filesystem::path d = std::filesystem::path(root) / h.first;
      if (!std::filesystem::is_directory(d)) continue;
      std::vector<std::string> inputs;
      for (const auto& e : std::filesystem::directory_iterator(d))
        if (e.is_regular_file()) inputs.push_back(e.path().string());
      std::sort(inputs.begin(), inputs.end());
      std::size_t loaded = 0, refused = 0;
      for (const std::string& in : inputs) {
        const std::vector<std::uint8_t> bytes = read_all(in);
        // anything but a load or an lvla::Error escapes (or crashes): a failure
        const int r = h.second(bytes.data(), bytes.size());
        const std::string name = std::filesystem::path(in).filename().string();
        // seeds are valid inputs; regression inputs each hold one defect the loader must refuse
        if (name.rfind("seed_", 0) == 0 && r != 0) {
          std::cerr << "lvla_fuzz_corpus: " << in << " is a seed (valid) but was refused\n";
          return 1;
        }
        if (name.rfind("regress_", 0) == 0 && r != 1) {
          std::cerr << "lvla_fuzz_corpus: " << in << " holds a defect but was loaded\n";
          return 1;
        }
        ++(r == 0 ? loaded : refused);
      }
      std::printf("%-14s %zu inputs: %zu loaded, %zu refused with an lvla::Error\n", h.first.c_str(), inputs.size(),
                  loaded, refused);
      files += inputs.size();
      ++targets;
    }
    if (targets == 0) {
      std::cerr << "lvla_fuzz_corpus: no corpus folder under " << root << "\n";
      return 2;
    }
    std::printf("%zu inputs of %zu targets replayed\n", files, targets);
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "lvla_fuzz_corpus: an input escaped with a non-lvla exception: " << e.what() << "\n";
    return 1;
  }
}
