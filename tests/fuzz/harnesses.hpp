// The fuzz harnesses of every loader (docs/reliability.md). Each takes arbitrary bytes, feeds them
// to one loader and accepts exactly two outcomes: a successful load (returns 0) or an lvla::Error
// (returns 1). Anything else (another exception, a crash, a sanitizer report, a leak) is a
// defect. fuzz_main.cpp turns
// one harness into a libFuzzer target; replay_main.cpp runs every harness over the committed
// corpus (tests/fuzz/corpus/<target>/) in the normal test suite, with any compiler.
#pragma once

#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "lvla/lvla.hpp"
#ifdef LVLA_FUZZ_HAVE_SIM
#include "lvla/sim/dataset.hpp"
#endif

namespace lvla_fuzz {

using namespace lvla;

// A per-process scratch file for loaders that read paths.
inline std::string scratch(const std::string& ext) {
  return (std::filesystem::temp_directory_path() / ("lvla_fuzz_" + std::to_string(::getpid()) + ext)).string();
}
inline std::string as_file(const std::uint8_t* data, std::size_t size, const std::string& ext) {
  const std::string path = scratch(ext);
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  return path;
}

// The tiny policy config every policy harness loads into (small enough for fast iterations).
inline PolicyConfig tiny_policy_config(AdapterKind kind) {
  PolicyConfig c;
  c.image_size = 8;
  c.patch = 4;
  c.cameras = 1;
  c.max_text_tokens = 4;
  c.vocab_size = 6;  // tiny_vocab(): <pad>, <unk> and four words
  c.state_dim = 3;
  c.action_dim = 2;
  c.horizon = 2;
  c.width = 8;
  c.heads = 2;
  c.prefix_layers = 1;
  c.decoder_layers = 1;
  c.mlp_hidden = 16;
  c.adapter.kind = kind;
  c.adapter.lora.rank = 2;
  return c;
}
inline WordTokenizer tiny_vocab() { return WordTokenizer::build({"pick red cube place"}); }

inline int safetensors(const std::uint8_t* d, std::size_t n) {
  try {
    const SafetensorsContents f = safetensors_from_bytes(d, n);
    for (const NamedTensor& t : f.tensors) (void)tensor_values<float>(t);
  } catch (const Error&) {
    return 1;
  }
  return 0;
}

// A store of one linear layer "lin" (weight (3, 4), bias (3)) in group "g".
struct SmallModel {
  ParamStore<float> store;
  Linear<float> lin;
  SmallModel() {
    store.add_group("g", {});
    linear_register(store, "g", "lin", 4, 3, true, lin);
    store.finalize();
  }
};

inline int params(const std::uint8_t* d, std::size_t n) {
  static SmallModel* m = new SmallModel();
  ParamStore<float>* store = &m->store;
  try {
    LoadParamsOptions o;
    o.allow_extra = (n % 2) == 1;
    params_from_tensors(safetensors_from_bytes(d, n), *store, o);
  } catch (const Error&) {
    return 1;
  }
  return 0;
}

inline int config(const std::uint8_t* d, std::size_t n) {
  nlohmann::json j = nlohmann::json::parse(d, d + n, nullptr, false);
  if (j.is_discarded()) return 1;  // not JSON: the JSON parser's business, covered by its own tests
  try {
    const PolicyConfig c = PolicyConfig::from_json(j);
    (void)c.to_json();
  } catch (const Error&) {
    return 1;
  }
  return 0;
}

inline int checkpoint(const std::uint8_t* d, std::size_t n) {
  const std::string path = as_file(d, n, ".safetensors");
  static VlaPolicy<float>* p = new VlaPolicy<float>(tiny_policy_config(AdapterKind::DualLora), tiny_vocab(), 1);
  int result = 0;
  try {
    (void)VlaPolicy<float>::read_checkpoint_header(path);
    p->load(path);
  } catch (const Error&) {
    result = 1;
  }
  try {
    p->load(path, true);  // the stream's start: the backbone only
  } catch (const Error&) {
  }
  std::remove(path.c_str());
  return result;
}

inline int adapters(const std::uint8_t* d, std::size_t n) {
  const std::string path = as_file(d, n, ".safetensors");
  static VlaPolicy<float>* lora = new VlaPolicy<float>(tiny_policy_config(AdapterKind::Lora), tiny_vocab(), 1);
  int result = 1;
  try {
    load_adapters(path, *lora->adapters(), lora->params());
    result = 0;
  } catch (const Error&) {
  }
  try {
    VlaPolicy<float> experts(tiny_policy_config(AdapterKind::Experts), tiny_vocab(), 1);
    load_adapters(path, *experts.adapters(), experts.params());
    result = 0;
  } catch (const Error&) {
  }
  std::remove(path.c_str());
  return result;
}

inline int replay(const std::uint8_t* d, std::size_t n) {
  const std::string path = as_file(d, n, ".safetensors");
  int result = 1;
  for (ReplayKind kind : {ReplayKind::Prefix, ReplayKind::Raw}) {
    try {
      ReplayMemory<float> m(kind, 16);
      m.load(path, tiny_policy_config(AdapterKind::None));  // the file's checks, then the policy's
      result = 0;
    } catch (const Error&) {
    }
  }
  std::remove(path.c_str());
  return result;
}

inline int tokenizer(const std::uint8_t* d, std::size_t n) {
  try {
    const WordTokenizer t = WordTokenizer::from_json(std::string(reinterpret_cast<const char*>(d), n));
    std::vector<int> ids;
    std::vector<unsigned char> valid;
    t.encode("pick the red cube", 6, ids, valid);
  } catch (const Error&) {
    return 1;
  }
  return 0;
}

// A complete learner state (of a tiny ER learner) whose learner.json is the input, sealed with
// a fresh manifest so that it gets past the checksums to the parser.
inline const std::string& base_state() {
  static const std::string dir = [] {
    const std::string d = scratch(".state_base");
    PolicyLearner<float> l(method_spec("er"), tiny_policy_config(AdapterKind::Lora), tiny_vocab(), LearnerConfig{});
    l.save_state(d);
    return d;
  }();
  return dir;
}

inline int learner_state(const std::uint8_t* d, std::size_t n) {
  const std::string dir = scratch(".state");
  std::error_code ec;
  std::filesystem::remove_all(dir, ec);
  int result = 0;
  try {
    SnapshotWriter w(dir, "fuzz");
    for (const auto& e : std::filesystem::directory_iterator(base_state())) {
      const std::string name = e.path().filename().string();
      if (name != kSnapshotManifest && name != "learner.json") std::filesystem::copy(e.path(), w.file(name));
    }
    std::ofstream(w.file("learner.json"), std::ios::binary)
        .write(reinterpret_cast<const char*>(d), static_cast<std::streamsize>(n));
    w.commit();
    PolicyLearner<float> r(method_spec("er"), tiny_policy_config(AdapterKind::Lora), tiny_vocab(), LearnerConfig{});
    r.load_state(dir);
  } catch (const Error&) {
    result = 1;
  }
  std::filesystem::remove_all(dir, ec);
  return result;
}

// A snapshot whose manifest is the input (the files it describes are a valid state's).
inline int snapshot(const std::uint8_t* d, std::size_t n) {
  const std::string dir = scratch(".snapshot");
  std::error_code ec;
  std::filesystem::remove_all(dir, ec);
  std::filesystem::copy(base_state(), dir, ec);
  std::ofstream(dir + "/" + kSnapshotManifest, std::ios::binary)
      .write(reinterpret_cast<const char*>(d), static_cast<std::streamsize>(n));
  int result = 0;
  try {
    (void)snapshot_verify(dir);
  } catch (const Error&) {
    result = 1;
  }
  std::filesystem::remove_all(dir, ec);
  return result;
}

#ifdef LVLA_FUZZ_HAVE_SIM
inline int hdf5(const std::uint8_t* d, std::size_t n) {
  const std::string path = as_file(d, n, ".hdf5");
  int result = 0;
  try {
    sim::DemoReadLimits limits;  // smaller than the defaults, so that a valid large file stays under the fuzzer's memory limit
    limits.max_array_bytes = limits.max_chunk_bytes = std::uint64_t(64) << 20;
    (void)sim::read_demo_dataset(path, limits);
  } catch (const Error&) {
    result = 1;
  }
  std::remove(path.c_str());
  return result;
}
#endif

// Every harness by target name.
inline const std::map<std::string, std::function<int(const std::uint8_t*, std::size_t)>>& harnesses() {
  static const std::map<std::string, std::function<int(const std::uint8_t*, std::size_t)>> h = {
      {"safetensors", safetensors}, {"params", params},   {"config", config},       {"checkpoint", checkpoint},
      {"adapters", adapters},       {"replay", replay},   {"tokenizer", tokenizer}, {"learner_state", learner_state},
      {"snapshot", snapshot},
#ifdef LVLA_FUZZ_HAVE_SIM
      {"hdf5", hdf5},
#endif
  };
  return h;
}

}  // namespace lvla_fuzz
