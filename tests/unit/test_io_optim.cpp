// Unit tests of checkpoint I/O (safetensors, [io]) and the optimizer (AdamW, clipping,
// schedules, [optim]). Expected values are computed by hand or by independent reference loops
// in this file, never taken from the code under test.
#include <catch2/catch.hpp>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <string>
#include <vector>

#include "lvla/io/atomic_file.hpp"
#include "lvla/core/param_store.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/io/params_io.hpp"
#include "lvla/io/snapshot.hpp"
#include "lvla/optim/optim.hpp"

namespace fs = std::filesystem;
using Catch::Contains;
using lvla::Dtype;
using lvla::Index;

namespace {

// A unique directory under the system temp dir, removed with everything in it.
struct TempDir {
  fs::path path;
  TempDir() {
    static int counter = 0;
    lvla::Rng rng(static_cast<std::uint64_t>(::getpid()) * 7919u + static_cast<std::uint64_t>(++counter));
    path = fs::temp_directory_path() /
           ("lvla_test_io_" + std::to_string(::getpid()) + "_" + std::to_string(counter) + "_" +
            std::to_string(rng.next_u64() % 1000000007ull));
    fs::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
  std::string file(const std::string& name) const { return (path / name).string(); }
  std::vector<std::string> entries() const {
    std::vector<std::string> out;
    for (const auto& e : fs::directory_iterator(path)) out.push_back(e.path().filename().string());
    std::sort(out.begin(), out.end());
    return out;
  }
};

std::vector<std::uint8_t> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<std::uint8_t>(std::istreambuf_iterator<char>(in), {});
}
void write_bytes(const std::string& path, const std::vector<std::uint8_t>& b) {
  std::ofstream out(path, std::ios::binary);
  out.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

// A safetensors buffer assembled by hand: length field, header text as given, data bytes.
std::vector<std::uint8_t> raw_file(const std::string& header, const std::vector<std::uint8_t>& data,
                                   std::uint64_t length_field) {
  std::vector<std::uint8_t> out(8);
  for (int i = 0; i < 8; ++i) out[i] = static_cast<std::uint8_t>(length_field >> (8 * i));
  out.insert(out.end(), header.begin(), header.end());
  out.insert(out.end(), data.begin(), data.end());
  return out;
}
std::vector<std::uint8_t> raw_file(const std::string& header, const std::vector<std::uint8_t>& data) {
  return raw_file(header, data, header.size());
}

std::uint32_t bits_of(float f) {
  std::uint32_t u;
  std::memcpy(&u, &f, 4);
  return u;
}
std::uint64_t bits_of(double d) {
  std::uint64_t u;
  std::memcpy(&u, &d, 8);
  return u;
}

// bfloat16 bits of a value through the public path: a one-element BF16 tensor.
template <class S>
std::uint16_t bf16_bits(S x) {
  const lvla::NamedTensor t = lvla::make_tensor<S>("x", {}, &x, Dtype::BF16);
  REQUIRE(t.bytes.size() == 2);
  return static_cast<std::uint16_t>(t.bytes[0] | (t.bytes[1] << 8));
}

// A small model: a frozen backbone (matrix + vector) and an adapter group (matrix).
template <class S>
struct TinyModel {
  lvla::ParamStore<S> store;
  lvla::MatMap<S> w = lvla::empty_map<S>(), dw = lvla::empty_map<S>();  // (2, 3)
  lvla::VecMap<S> b{nullptr, 0}, db{nullptr, 0};                        // (3)
  lvla::MatMap<S> a = lvla::empty_map<S>(), da = lvla::empty_map<S>();  // (2, 2)
  explicit TinyModel(std::uint64_t seed = 1, Index a_rows = 2) {
    store.add_group("backbone", lvla::ParamGroupOptions{1e-3, 0.0, true});
    store.add_group("adapter", lvla::ParamGroupOptions{1e-2, 0.1, false});
    store.add("backbone", "enc.w", 2, 3, &w, &dw);
    store.add("backbone", "enc.b", 3, &b, &db);
    store.add("adapter", "enc.lora.a", a_rows, 2, &a, &da);
    store.finalize();
    lvla::Rng rng(seed);
    for (auto& g : store.groups()) rng.fill_normal(g.value);
  }
};

}  // namespace

// ============================================================================================
// safetensors, low level
// ============================================================================================

TEST_CASE("safetensors: BF16 rounds to nearest even on write and widens exactly on read", "[io]") {
  // 1 = 0x3F80; one bf16 ulp at 1 is 2^-7.
  CHECK(bf16_bits(1.0f) == 0x3F80);
  CHECK(bf16_bits(-2.0f) == 0xC000);
  CHECK(bf16_bits(1.0f + 0x1p-8f) == 0x3F80);              // tie, rounds to the even 0x3F80
  CHECK(bf16_bits(1.0f + 3 * 0x1p-8f) == 0x3F82);          // tie between 0x3F81 and 0x3F82
  CHECK(bf16_bits(1.0f + 0x1p-8f + 0x1p-20f) == 0x3F81);   // just above the tie
  CHECK(bf16_bits(1.0f + 0x1p-8f - 0x1p-20f) == 0x3F80);   // just below the tie
  CHECK(bf16_bits(3.4e38f) == 0x7F80);                     // rounds past the largest bf16: +inf
  CHECK((bf16_bits(std::nanf("")) & 0x7F80) == 0x7F80);    // NaN stays NaN
  CHECK((bf16_bits(std::nanf("")) & 0x007F) != 0);
  // Doubles round once: 1 + 2^-8 + 2^-30 is above the tie, though rounding it to float first
  // would land exactly on the tie and then round down.
  CHECK(bf16_bits(1.0 + 0x1p-8 + 0x1p-30) == 0x3F81);
  CHECK(bf16_bits(1.0 + 0x1p-8) == 0x3F80);
  CHECK(bf16_bits(-(1.0 + 3 * 0x1p-8)) == 0xBF82);
  CHECK(bf16_bits(1e-50) == 0x0000);
  CHECK(bf16_bits(1e300) == 0x7F80);

  // Reading: 0x3F81 is exactly 1 + 2^-7, 0xC0A0 is -5.
  lvla::NamedTensor t{"x", Dtype::BF16, {2}, {0x81, 0x3F, 0xA0, 0xC0}};
  const std::vector<double> d = lvla::tensor_values<double>(t);
  CHECK(d[0] == 1.0 + 0x1p-7);
  CHECK(d[1] == -5.0);
  const std::vector<float> f = lvla::tensor_values<float>(t);
  CHECK(f[0] == 1.0f + 0x1p-7f);
}

TEST_CASE("safetensors: round trip of rank 0/1/3 tensors and metadata, memory and file", "[io]") {
  const double scalar = -1.25e-3;
  const std::vector<float> vec{1.5f, -2.0f, 3.25f, 1e-30f, -0.0f};
  std::vector<double> cube(2 * 3 * 4);
  lvla::Rng rng(7);
  for (double& x : cube) x = rng.normal();
  lvla::TensorDict tensors;
  tensors.push_back(lvla::make_tensor<double>("head.scale", {}, &scalar));
  tensors.push_back(lvla::make_tensor<float>("head.bias", {5}, vec.data()));
  tensors.push_back(lvla::make_tensor<double>("body.cube", {2, 3, 4}, cube.data(), Dtype::BF16));
  tensors.push_back(lvla::make_tensor<double>("body.cube64", {2, 3, 4}, cube.data()));
  tensors.push_back(lvla::NamedTensor{"empty", Dtype::F32, {0, 3}, {}});
  tensors.push_back(lvla::NamedTensor{"counter", Dtype::I64, {}, {42, 0, 0, 0, 0, 0, 0, 0}});
  const lvla::Metadata meta{{"format", "pt"}, {"task", "pick \"red\" cube"}, {"empty", ""}};

  auto check = [&](const lvla::SafetensorsContents& c) {
    REQUIRE(c.tensors.size() == tensors.size());
    CHECK(c.metadata == meta);
    for (const lvla::NamedTensor& want : tensors) {
      const lvla::NamedTensor* got = c.find(want.name);
      REQUIRE(got != nullptr);
      CHECK(got->dtype == want.dtype);
      CHECK(got->shape == want.shape);
      CHECK(got->bytes == want.bytes);
    }
    CHECK(lvla::tensor_values<double>(*c.find("head.scale"))[0] == scalar);
    const std::vector<float> v = lvla::tensor_values<float>(*c.find("head.bias"));
    for (std::size_t i = 0; i < vec.size(); ++i) CHECK(bits_of(v[i]) == bits_of(vec[i]));
    const std::vector<double> c64 = lvla::tensor_values<double>(*c.find("body.cube64"));
    const std::vector<double> c16 = lvla::tensor_values<double>(*c.find("body.cube"));
    for (std::size_t i = 0; i < cube.size(); ++i) {
      CHECK(bits_of(c64[i]) == bits_of(cube[i]));
      CHECK(std::fabs(c16[i] - cube[i]) <= std::fabs(cube[i]) * 0x1p-8);  // half a bf16 ulp
      CHECK((bits_of(static_cast<float>(c16[i])) & 0xFFFFu) == 0u);
    }
  };

  const std::vector<std::uint8_t> bytes = lvla::safetensors_to_bytes(tensors, meta);
  check(lvla::safetensors_from_bytes(bytes));

  TempDir dir;
  const std::string path = dir.file("model.safetensors");
  lvla::safetensors_save(path, tensors, meta);
  CHECK(read_bytes(path) == bytes);
  check(lvla::safetensors_load(path));
  CHECK(dir.entries() == std::vector<std::string>{"model.safetensors"});

  // No tensors and no metadata: "{}" padded to 8 bytes.
  const std::vector<std::uint8_t> empty = lvla::safetensors_to_bytes({});
  CHECK(empty == raw_file("{}      ", {}));
  CHECK(lvla::safetensors_from_bytes(empty).tensors.empty());
}

TEST_CASE("safetensors: a small file matches the hand-computed byte layout", "[io]") {
  const double half = 0.5;
  const float pair[2] = {1.0f, -2.0f};
  lvla::TensorDict tensors;
  tensors.push_back(lvla::make_tensor<float>("b", {2}, pair));
  tensors.push_back(lvla::make_tensor<double>("a", {}, &half));
  const std::vector<std::uint8_t> bytes = lvla::safetensors_to_bytes(tensors, {{"format", "pt"}});

  // F64 "a" first (larger dtypes first), then F32 "b"; keys sorted; 32 + 52 + 54 = 138 bytes
  // of JSON padded with 6 spaces to 144 = 18 * 8.
  const std::string json =
      R"({"__metadata__":{"format":"pt"},)"
      R"("a":{"data_offsets":[0,8],"dtype":"F64","shape":[]},)"
      R"("b":{"data_offsets":[8,16],"dtype":"F32","shape":[2]}})";
  REQUIRE(json.size() == 138);
  std::vector<std::uint8_t> expected{144, 0, 0, 0, 0, 0, 0, 0};
  expected.insert(expected.end(), json.begin(), json.end());
  expected.insert(expected.end(), 6, ' ');
  const std::vector<std::uint8_t> data{0, 0, 0, 0, 0, 0, 0xE0, 0x3F,  // 0.5 = 0x3FE0000000000000
                                       0, 0, 0x80, 0x3F,              // 1.0f = 0x3F800000
                                       0, 0, 0, 0xC0};                // -2.0f = 0xC0000000
  expected.insert(expected.end(), data.begin(), data.end());
  CHECK(bytes.size() == 8 + 144 + 16);
  CHECK(bytes == expected);
}

TEST_CASE("safetensors: every corruption is an lvla::Error naming the tensor", "[io][bad-input]") {
  const std::vector<std::uint8_t> eight(8, 0);
  const std::string one = R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})";
  // The well-formed reference the cases below break.
  REQUIRE_NOTHROW(lvla::safetensors_from_bytes(raw_file(one, eight)));

  auto fails = [](const std::vector<std::uint8_t>& b) { return lvla::safetensors_from_bytes(b); };

  SECTION("truncated") {
    CHECK_THROWS_WITH(fails({1, 0, 0}), Contains("truncated") && Contains("<memory>"));
    std::vector<std::uint8_t> cut = raw_file(one, eight);
    cut.pop_back();
    CHECK_THROWS_WITH(fails(cut), Contains("'w'") && Contains("run past"));
    std::vector<std::uint8_t> in_header = raw_file(one, eight);
    in_header.resize(8 + one.size() / 2);
    CHECK_THROWS_WITH(fails(in_header), Contains("header length"));
  }
  SECTION("bad header length") {
    CHECK_THROWS_WITH(fails(raw_file(one, eight, 0)), Contains("header length 0"));
    CHECK_THROWS_WITH(fails(raw_file(one, eight, one.size() + 9)), Contains("exceeds the"));
    CHECK_THROWS_WITH(fails(raw_file(one, eight, 1ull << 62)), Contains("exceeds the limit"));
    CHECK_THROWS_WITH(fails(raw_file(one, eight, 100000001)), Contains("exceeds the limit"));
  }
  SECTION("malformed JSON or not an object") {
    CHECK_THROWS_WITH(fails(raw_file(R"({"w":{"dtype":"F32",)", eight)),
                      Contains("not well-formed JSON"));
    CHECK_THROWS_WITH(fails(raw_file(R"({"w" 1})", {})), Contains("not well-formed JSON"));
    CHECK_THROWS_WITH(fails(raw_file("[1, 2, 3]", {})), Contains("start with '{'"));
    CHECK_THROWS_WITH(fails(raw_file("\"abc\"", {})), Contains("start with '{'"));
    CHECK_THROWS_WITH(fails(raw_file(R"({"w":[1]})", {})), Contains("'w'") && Contains("object"));
    CHECK_THROWS_WITH(fails(raw_file(R"({"__metadata__":{"k":1}})", {})),
                      Contains("__metadata__") && Contains("'k'"));
    CHECK_THROWS_WITH(fails(raw_file(R"({"__metadata__":[]})", {})), Contains("__metadata__"));
  }
  SECTION("duplicate, incomplete or malformed entries") {
    const std::string dup = R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},)"
                            R"("w":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})";
    CHECK_THROWS_WITH(fails(raw_file(dup, eight)), Contains("'w'") && Contains("twice"));
    CHECK_THROWS_WITH(fails(raw_file(R"({"w":{"dtype":"F32","shape":[2]}})", eight)),
                      Contains("'w'") && Contains("data_offsets"));
    CHECK_THROWS_WITH(
        fails(raw_file(R"({"w":{"dtype":"F32","shape":[-2],"data_offsets":[0,8]}})", eight)),
        Contains("'w'") && Contains("non-negative"));
    CHECK_THROWS_WITH(
        fails(raw_file(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0.0,8]}})", eight)),
        Contains("'w'") && Contains("data_offsets"));
    CHECK_THROWS_WITH(
        fails(raw_file(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[8,0]}})", eight)),
        Contains("'w'") && Contains("begin > end"));
    CHECK_THROWS_WITH(fails(raw_file(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8],)"
                                     R"("extra":1}})", eight)),
                      Contains("'w'") && Contains("unexpected field"));
    CHECK_THROWS_WITH(
        fails(raw_file(R"({"w":{"dtype":"F32","shape":[4294967296,4294967296,4],)"
                       R"("data_offsets":[0,8]}})", eight)),
        Contains("'w'") && Contains("overflows"));
  }
  SECTION("unknown dtype") {
    CHECK_THROWS_WITH(
        fails(raw_file(R"({"w":{"dtype":"Q7","shape":[2],"data_offsets":[0,8]}})", eight)),
        Contains("'w'") && Contains("unknown dtype 'Q7'"));
  }
  SECTION("shape x dtype size differs from the byte range") {
    CHECK_THROWS_WITH(
        fails(raw_file(R"({"w":{"dtype":"F32","shape":[3],"data_offsets":[0,8]}})", eight)),
        Contains("'w'") && Contains("12 bytes"));
    CHECK_THROWS_WITH(
        fails(raw_file(R"({"w":{"dtype":"F64","shape":[2],"data_offsets":[0,8]}})", eight)),
        Contains("'w'") && Contains("16 bytes"));
  }
  SECTION("range out of bounds") {
    CHECK_THROWS_WITH(
        fails(raw_file(R"({"w":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}})", eight)),
        Contains("'w'") && Contains("run past the data section of 8 bytes"));
  }
  SECTION("overlapping ranges, holes and uncovered bytes") {
    const std::vector<std::uint8_t> twelve(12, 0);
    CHECK_THROWS_WITH(fails(raw_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
                                     R"("b":{"dtype":"F32","shape":[2],"data_offsets":[4,12]}})",
                                     twelve)),
                      Contains("'b'") && Contains("overlaps tensor 'a'"));
    CHECK_THROWS_WITH(fails(raw_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},)"
                                     R"("b":{"dtype":"F32","shape":[1],"data_offsets":[8,12]}})",
                                     twelve)),
                      Contains("'b'") && Contains("hole of 4 bytes"));
    CHECK_THROWS_WITH(fails(raw_file(one, twelve)), Contains("4 bytes after the last tensor"));
  }
  SECTION("a file on disk is named in the message") {
    TempDir dir;
    const std::string path = dir.file("broken.safetensors");
    write_bytes(path, raw_file(R"({"w":{"dtype":"Q7","shape":[2],"data_offsets":[0,8]}})", eight));
    CHECK_THROWS_WITH(lvla::safetensors_load(path), Contains(path) && Contains("'w'"));
    CHECK_THROWS_WITH(lvla::safetensors_load(dir.file("absent.safetensors")),
                      Contains("absent.safetensors"));
    CHECK_THROWS_WITH(lvla::safetensors_load(dir.path.string()), Contains("not a regular file"));
  }
}

TEST_CASE("safetensors: random corruptions parse or throw lvla::Error, nothing else",
          "[io][bad-input]") {
  const float x[3] = {1.0f, 2.0f, 3.0f};
  const double y = 4.0;
  const std::vector<std::uint8_t> good = lvla::safetensors_to_bytes(
      {lvla::make_tensor<float>("a.w", {3}, x), lvla::make_tensor<double>("a.s", {}, &y),
       lvla::make_tensor<float>("a.m", {1, 3}, x, Dtype::BF16)},
      {{"k", "v"}});
  lvla::Rng rng(5);
  int rejected = 0;
  for (int trial = 0; trial < 3000; ++trial) {
    std::vector<std::uint8_t> b = good;
    const int kind = static_cast<int>(rng.uniform_int(3));
    if (kind == 0) {  // flip a few bytes anywhere (the length field included)
      for (int k = 0; k < 1 + static_cast<int>(rng.uniform_int(3)); ++k)
        b[rng.uniform_int(b.size())] = static_cast<std::uint8_t>(rng.uniform_int(256));
    } else if (kind == 1) {  // truncate
      b.resize(rng.uniform_int(b.size()));
    } else {  // replace one header byte by a JSON-significant character
      const char* special = "{}[]\",:0-9e. ";
      b[8 + rng.uniform_int(b.size() - 8 - 26)] =
          static_cast<std::uint8_t>(special[rng.uniform_int(std::strlen(special))]);
    }
    try {
      lvla::safetensors_from_bytes(b);
    } catch (const lvla::Error&) {
      ++rejected;
    }  // any other exception type escapes and fails the case
  }
  CHECK(rejected > 1500);
}

TEST_CASE("safetensors: the writer rejects invalid tensor lists", "[io][bad-input]") {
  const float x[2] = {1.0f, 2.0f};
  lvla::TensorDict twice{lvla::make_tensor<float>("w", {2}, x), lvla::make_tensor<float>("w", {2}, x)};
  CHECK_THROWS_WITH(lvla::safetensors_to_bytes(twice), Contains("'w'") && Contains("twice"));
  lvla::TensorDict short_bytes{lvla::NamedTensor{"w", Dtype::F32, {3}, {0, 0, 0, 0}}};
  CHECK_THROWS_WITH(lvla::safetensors_to_bytes(short_bytes),
                    Contains("'w'") && Contains("needs 12 bytes, got 4"));
  lvla::TensorDict reserved{lvla::make_tensor<float>("__metadata__", {2}, x)};
  CHECK_THROWS_AS(lvla::safetensors_to_bytes(reserved), lvla::Error);
  CHECK_THROWS_WITH(lvla::make_tensor<float>("w", {2}, x, Dtype::I32), Contains("I32"));
  CHECK_THROWS_AS(lvla::dtype_from_name("f32"), lvla::Error);
}

TEST_CASE("write_file_atomic: writes and replaces whole files, names its caller in errors, leaves no temporary", "[io][bad-input]") {
  TempDir dir;
  const std::string path = dir.file("table.json");
  lvla::write_file_atomic(path, std::string("{\"a\": 1}\n"));
  const std::vector<std::uint8_t> first = read_bytes(path);
  CHECK(std::string(first.begin(), first.end()) == "{\"a\": 1}\n");
  // a second write replaces the content whole; an empty text gives an empty file
  lvla::write_file_atomic(path, std::string("[]"), "results");
  CHECK(read_bytes(path) == std::vector<std::uint8_t>{'[', ']'});
  const std::string empty = dir.file("empty.txt");
  lvla::write_file_atomic(empty, std::string());
  CHECK(fs::exists(empty));
  CHECK(fs::file_size(empty) == 0);
  // bad paths: a missing directory, a directory as the target, an empty path; each error starts
  // with the caller's name and the existing files stay as they were
  CHECK_THROWS_WITH(lvla::write_file_atomic(dir.file("no/such/table.json"), std::string("x"), "results"),
                    Contains("results: cannot create temporary file") && Contains("no/such/table.json"));
  fs::create_directories(dir.path / "taken");
  write_bytes(dir.file("taken/keep"), {7});
  CHECK_THROWS_WITH(lvla::write_file_atomic(dir.file("taken"), std::string("x"), "results"),
                    Contains("results: cannot rename") && Contains("unchanged"));
  CHECK(read_bytes(dir.file("taken/keep")) == std::vector<std::uint8_t>{7});
  CHECK_THROWS_WITH(lvla::write_file_atomic(dir.file("sub/"), std::string("x")), Contains("names a directory"));
  CHECK_THROWS_AS(lvla::write_file_atomic("", std::string("x")), lvla::Error);
  CHECK_THROWS_AS(lvla::write_file_atomic(path, nullptr, 3), lvla::Error);
  CHECK(read_bytes(path) == std::vector<std::uint8_t>{'[', ']'});
  CHECK(dir.entries() == std::vector<std::string>{"empty.txt", "table.json", "taken"});
}

TEST_CASE("safetensors: writes are atomic and leave no temporary file", "[io][bad-input]") {
  TempDir dir;
  const float x[2] = {1.0f, 2.0f};
  const lvla::TensorDict good{lvla::make_tensor<float>("w", {2}, x)};
  const std::string path = dir.file("ckpt.safetensors");
  lvla::safetensors_save(path, good);
  const std::vector<std::uint8_t> before = read_bytes(path);
  REQUIRE(!before.empty());

  // A directory that does not exist: an error naming the path, nothing created.
  const std::string nowhere = dir.file("no/such/dir/ckpt.safetensors");
  CHECK_THROWS_WITH(lvla::safetensors_save(nowhere, good), Contains("ckpt.safetensors"));
  CHECK(!fs::exists(dir.path / "no"));

  // An invalid tensor list: the existing file stays as it was.
  const lvla::TensorDict bad{lvla::NamedTensor{"w", Dtype::F32, {3}, {0, 0, 0, 0}}};
  CHECK_THROWS_AS(lvla::safetensors_save(path, bad), lvla::Error);
  CHECK(read_bytes(path) == before);

  // The target is a non-empty directory: the rename fails after the data was written; the
  // directory and its content survive and the temporary file is removed.
  fs::create_directories(dir.path / "taken");
  write_bytes(dir.file("taken/keep"), {1, 2, 3});
  CHECK_THROWS_WITH(lvla::safetensors_save(dir.file("taken"), good), Contains("taken"));
  CHECK(fs::is_directory(dir.path / "taken"));
  CHECK(read_bytes(dir.file("taken/keep")) == std::vector<std::uint8_t>{1, 2, 3});

  // Overwriting works and replaces the content.
  const float y[3] = {3.0f, 4.0f, 5.0f};
  lvla::safetensors_save(path, {lvla::make_tensor<float>("v", {3}, y)});
  CHECK(lvla::safetensors_load(path).find("v") != nullptr);
  CHECK(lvla::safetensors_load(path).find("w") == nullptr);

  CHECK(dir.entries() == std::vector<std::string>{"ckpt.safetensors", "taken"});
}

TEST_CASE("snapshots appear whole or not at all, and a damaged one is refused saying what is wrong", "[io][bad-input]") {
  TempDir dir;
  const std::string snap = dir.file("state/task-0001");
  {  // an uncommitted writer leaves nothing behind
    lvla::SnapshotWriter w(snap, "test");
    lvla::write_file_atomic(w.file("a.bin"), std::string("half"));
  }
  CHECK(!fs::exists(snap));
  CHECK(fs::is_empty(dir.path / "state"));
  auto make = [&](const std::string& a, const std::string& b) {
    lvla::SnapshotWriter w(snap, "test");
    lvla::write_file_atomic(w.file("a.bin"), a);
    lvla::write_file_atomic(w.file("b.json"), b);
    w.commit({{"tasks_done", 1}});
  };
  make("0123456789", "{}");
  CHECK(lvla::snapshot_verify(snap).at("tasks_done") == 1);
  make("abcdefghij", "[]");  // replacing one: the new content, no leftover beside it
  CHECK(read_bytes(snap + "/a.bin")[0] == 'a');
  CHECK(lvla::snapshot_valid(snap));
  CHECK(fs::is_empty(dir.path / "state") == false);
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir.path / "state")) names.push_back(e.path().filename().string());
  CHECK(names == std::vector<std::string>{"task-0001"});
  // damage of every kind
  std::vector<std::uint8_t> bytes = read_bytes(snap + "/a.bin");
  bytes[3] ^= 1;
  write_bytes(snap + "/a.bin", bytes);
  CHECK_THROWS_WITH(lvla::snapshot_verify(snap), Contains("a.bin") && Contains("damaged"));
  bytes[3] ^= 1;
  bytes.pop_back();
  write_bytes(snap + "/a.bin", bytes);
  CHECK_THROWS_WITH(lvla::snapshot_verify(snap), Contains("9 bytes") && Contains("10 bytes"));
  fs::remove(snap + "/a.bin");
  CHECK_THROWS_WITH(lvla::snapshot_verify(snap), Contains("lacks 'a.bin'"));
  make("0123456789", "{}");
  write_bytes(snap + "/manifest.json", {'{', '"'});
  CHECK_THROWS_WITH(lvla::snapshot_verify(snap), Contains("not valid JSON"));
  const std::string odd = R"({"format": 1, "files": {}, "info": {}})";  // escaped as a json type_error
  write_bytes(snap + "/manifest.json", std::vector<std::uint8_t>(odd.begin(), odd.end()));
  CHECK_THROWS_WITH(lvla::snapshot_verify(snap), Contains("not an lvla snapshot manifest"));
  CHECK_FALSE(lvla::snapshot_valid(snap));
  fs::remove(snap + "/manifest.json");
  std::string why;
  CHECK_FALSE(lvla::snapshot_valid(snap, &why));
  CHECK_THAT(why, Contains("not a complete snapshot"));
  CHECK_THROWS_WITH(lvla::snapshot_verify(dir.file("none")), Contains("no snapshot at"));
  // a staging folder may hold plain files only
  {
    lvla::SnapshotWriter w(dir.file("other"), "test");
    fs::create_directories(w.staging() + "/sub");
    CHECK_THROWS_WITH(w.commit(), Contains("plain files only"));
  }
  CHECK(!fs::exists(dir.file("other")));
}

TEST_CASE("remove_stale_temporaries removes what dead processes left, nothing else", "[io]") {
  TempDir dir;
  const std::string dead = "999999999";  // above any pid_max: no such process
  const std::string mine = std::to_string(::getpid());
  write_bytes(dir.file(".run.json.tmp-" + dead + "-3"), {1});
  fs::create_directories(dir.path / (".task-0002.staging-" + dead + "-1"));
  write_bytes(dir.file(".task-0002.staging-" + dead + "-1/policy.safetensors"), {1});
  write_bytes(dir.file(".run.json.tmp-" + mine + "-1"), {1});  // this process's: in flight
  write_bytes(dir.file("run.json"), {1});
  write_bytes(dir.file(".hidden"), {1});
  std::vector<std::string> removed = lvla::remove_stale_temporaries(dir.path.string());
  std::sort(removed.begin(), removed.end());
  CHECK(removed == std::vector<std::string>{".run.json.tmp-" + dead + "-3", ".task-0002.staging-" + dead + "-1"});
  CHECK(dir.entries() == std::vector<std::string>{".hidden", ".run.json.tmp-" + mine + "-1", "run.json"});
  CHECK(lvla::remove_stale_temporaries(dir.file("missing")).empty());
}

// ============================================================================================
// safetensors, ParamStore level
// ============================================================================================

TEST_CASE("save_params/load_params: names, shapes and dtypes round trip", "[io]") {
  TempDir dir;
  TinyModel<double> src(11);
  const std::string path = dir.file("params.safetensors");
  lvla::save_params(path, src.store, {{"step", "7"}});

  // Stored under the ParamStore names; a vector is [n], a matrix [rows, cols].
  const lvla::SafetensorsContents c = lvla::safetensors_load(path);
  REQUIRE(c.tensors.size() == 3);
  CHECK(c.find("enc.w")->shape == std::vector<std::uint64_t>{2, 3});
  CHECK(c.find("enc.b")->shape == std::vector<std::uint64_t>{3});
  CHECK(c.find("enc.lora.a")->shape == std::vector<std::uint64_t>{2, 2});
  CHECK(c.find("enc.w")->dtype == Dtype::F64);
  CHECK(c.metadata.at("step") == "7");
  // The matrix is stored row-major: element (1, 0) is the fourth value.
  CHECK(lvla::tensor_values<double>(*c.find("enc.w"))[3] == src.w(1, 0));

  SECTION("F64 into double is bit-identical") {
    TinyModel<double> dst(99);
    const lvla::LoadParamsReport r = lvla::load_params(path, dst.store);
    CHECK(r.loaded.size() == 3);
    CHECK(r.metadata.at("step") == "7");
    for (std::size_t g = 0; g < 2; ++g)
      for (Index i = 0; i < src.store.groups()[g].size(); ++i)
        CHECK(bits_of(dst.store.groups()[g].value[i]) == bits_of(src.store.groups()[g].value[i]));
    CHECK(dst.b[2] == src.b[2]);  // the views see the loaded buffer
  }
  SECTION("F64 into float rounds to nearest; F32 file from a float store") {
    TinyModel<float> dst(99);
    lvla::load_params(path, dst.store);
    for (std::size_t g = 0; g < 2; ++g)
      for (Index i = 0; i < src.store.groups()[g].size(); ++i)
        CHECK(dst.store.groups()[g].value[i] == static_cast<float>(src.store.groups()[g].value[i]));
    lvla::save_params(dir.file("f32.safetensors"), dst.store);
    CHECK(lvla::safetensors_load(dir.file("f32.safetensors")).find("enc.w")->dtype == Dtype::F32);
    TinyModel<double> back(5);
    lvla::load_params(dir.file("f32.safetensors"), back.store);
    CHECK(back.w(1, 2) == static_cast<double>(dst.w(1, 2)));
  }
  SECTION("BF16 keeps 8 significant bits") {
    lvla::save_params(dir.file("bf16.safetensors"), src.store, {}, Dtype::BF16);
    CHECK(fs::file_size(dir.file("bf16.safetensors")) < fs::file_size(path));
    TinyModel<double> dst(99);
    lvla::load_params(dir.file("bf16.safetensors"), dst.store);
    for (std::size_t g = 0; g < 2; ++g)
      for (Index i = 0; i < src.store.groups()[g].size(); ++i) {
        const double want = src.store.groups()[g].value[i];
        const double got = dst.store.groups()[g].value[i];
        CHECK(std::fabs(got - want) <= std::fabs(want) * 0x1p-8);
        CHECK((bits_of(static_cast<float>(got)) & 0xFFFFu) == 0u);
      }
  }
  SECTION("group filters on save and load") {
    lvla::save_params(dir.file("adapter.safetensors"), src.store, {}, Dtype::F64, {"adapter"});
    const lvla::SafetensorsContents a = lvla::safetensors_load(dir.file("adapter.safetensors"));
    REQUIRE(a.tensors.size() == 1);
    CHECK(a.tensors[0].name == "enc.lora.a");

    TinyModel<double> dst(99);
    const double kept = dst.w(0, 0);
    lvla::LoadParamsOptions only_adapter;
    only_adapter.groups = {"adapter"};
    const lvla::LoadParamsReport r = lvla::load_params(path, dst.store, only_adapter);
    CHECK(r.loaded == std::vector<std::string>{"enc.lora.a"});
    CHECK(r.skipped.size() == 2);
    CHECK(dst.w(0, 0) == kept);
    CHECK(dst.a(1, 1) == src.a(1, 1));
    // The adapter-only file is complete for the adapter group.
    TinyModel<double> dst2(98);
    REQUIRE_NOTHROW(lvla::load_params(dir.file("adapter.safetensors"), dst2.store, only_adapter));
    CHECK(dst2.a(0, 1) == src.a(0, 1));
  }
}

TEST_CASE("load_params: mismatches against the model are errors naming the tensor",
          "[io][bad-input]") {
  TempDir dir;
  TinyModel<double> src(3);
  const std::string path = dir.file("p.safetensors");
  lvla::save_params(path, src.store);
  TinyModel<double> dst(4);
  const Eigen::VectorXd before0 = dst.store.groups()[0].value;
  const Eigen::VectorXd before1 = dst.store.groups()[1].value;
  auto unchanged = [&] {
    return dst.store.groups()[0].value == before0 && dst.store.groups()[1].value == before1;
  };

  SECTION("wrong shape") {
    TinyModel<double> other(3, 3);  // enc.lora.a is (3, 2) there
    lvla::save_params(dir.file("other.safetensors"), other.store);
    CHECK_THROWS_WITH(lvla::load_params(dir.file("other.safetensors"), dst.store),
                      Contains("'enc.lora.a'") && Contains("[3, 2]") && Contains("[2, 2]") &&
                          Contains("other.safetensors"));
    // A vector stored as a (1, n) matrix is not a vector.
    lvla::TensorDict t = lvla::params_to_tensors(src.store);
    for (lvla::NamedTensor& n : t)
      if (n.name == "enc.b") n.shape = {1, 3};
    lvla::safetensors_save(dir.file("row.safetensors"), t);
    CHECK_THROWS_WITH(lvla::load_params(dir.file("row.safetensors"), dst.store),
                      Contains("'enc.b'") && Contains("[1, 3]"));
    CHECK(unchanged());
  }
  SECTION("missing tensor") {
    lvla::save_params(dir.file("partial.safetensors"), src.store, {}, Dtype::F64, {"backbone"});
    CHECK_THROWS_WITH(lvla::load_params(dir.file("partial.safetensors"), dst.store),
                      Contains("'enc.lora.a'") && Contains("missing"));
    CHECK(unchanged());
    lvla::LoadParamsOptions lenient;
    lenient.allow_missing = true;
    const lvla::LoadParamsReport r =
        lvla::load_params(dir.file("partial.safetensors"), dst.store, lenient);
    CHECK(r.missing == std::vector<std::string>{"enc.lora.a"});
    CHECK(dst.store.groups()[1].value == before1);
    CHECK(dst.w(1, 1) == src.w(1, 1));
  }
  SECTION("extra tensor") {
    lvla::TensorDict t = lvla::params_to_tensors(src.store);
    const double one = 1.0;
    t.push_back(lvla::make_tensor<double>("dec.gain", {1}, &one));
    lvla::safetensors_save(dir.file("extra.safetensors"), t);
    CHECK_THROWS_WITH(lvla::load_params(dir.file("extra.safetensors"), dst.store),
                      Contains("'dec.gain'") && Contains("not in the model"));
    CHECK(unchanged());
    lvla::LoadParamsOptions lenient;
    lenient.allow_extra = true;
    const lvla::LoadParamsReport r =
        lvla::load_params(dir.file("extra.safetensors"), dst.store, lenient);
    CHECK(r.extra == std::vector<std::string>{"dec.gain"});
    CHECK(dst.a(0, 0) == src.a(0, 0));
  }
  SECTION("dtype that is not a float, unknown group, unfinalized store") {
    lvla::TensorDict t = lvla::params_to_tensors(src.store);
    for (lvla::NamedTensor& n : t)
      if (n.name == "enc.b") n = lvla::NamedTensor{"enc.b", Dtype::I64, {3}, std::vector<std::uint8_t>(24)};
    lvla::safetensors_save(dir.file("int.safetensors"), t);
    CHECK_THROWS_WITH(lvla::load_params(dir.file("int.safetensors"), dst.store),
                      Contains("'enc.b'") && Contains("I64"));
    lvla::LoadParamsOptions bad_group;
    bad_group.groups = {"decoder"};
    CHECK_THROWS_WITH(lvla::load_params(path, dst.store, bad_group), Contains("'decoder'"));
    CHECK_THROWS_WITH(lvla::save_params(path, src.store, {}, Dtype::F64, {"decoder"}),
                      Contains("'decoder'"));
    CHECK_THROWS_WITH(lvla::save_params(path, src.store, {}, Dtype::F16), Contains("F16"));
    lvla::ParamStore<double> empty;
    CHECK_THROWS_WITH(lvla::load_params(path, empty), Contains("finalized"));
    CHECK(unchanged());
  }
}

// ============================================================================================
// optimizer
// ============================================================================================

namespace {

// Two trainable groups with different lr / weight decay and one frozen group.
struct ThreeGroups {
  lvla::ParamStore<double> store;
  lvla::VecMap<double> p1{nullptr, 0}, g1{nullptr, 0};                            // (2)
  lvla::MatMap<double> p2 = lvla::empty_map<double>(), g2 = lvla::empty_map<double>();  // (1, 1)
  lvla::VecMap<double> p3{nullptr, 0}, g3{nullptr, 0};                            // (2)
  ThreeGroups() {
    store.add_group("fast", lvla::ParamGroupOptions{0.1, 0.01, false});
    store.add_group("slow", lvla::ParamGroupOptions{0.01, 0.5, false});
    store.add_group("frozen", lvla::ParamGroupOptions{0.1, 0.1, true});
    store.add("fast", "p1", 2, &p1, &g1);
    store.add("slow", "p2", 1, 1, &p2, &g2);
    store.add("frozen", "p3", 2, &p3, &g3);
    store.finalize();
  }
};

}  // namespace

TEST_CASE("AdamW: one step equals the hand computation", "[optim]") {
  ThreeGroups m;
  m.p1 << 1.0, -2.0;
  m.p2(0, 0) = 4.0;
  m.p3 << 5.0, 6.0;
  m.g1 << 0.5, -0.25;
  m.g2(0, 0) = 2.0;
  m.g3 << 1.0, 1.0;
  lvla::AdamW<double> opt(m.store);  // beta1 0.9, beta2 0.999, eps 1e-8

  opt.step(m.store);
  // First step: m = (1 - b1) g, v = (1 - b2) g^2, so m_hat = g, v_hat = g^2 and
  // p <- p (1 - lr wd) - lr g / (|g| + eps).
  CHECK(m.p1[0] == Approx(1.0 * (1 - 0.1 * 0.01) - 0.1 * 0.5 / (0.5 + 1e-8)).epsilon(1e-14));
  CHECK(m.p1[1] == Approx(-2.0 * (1 - 0.1 * 0.01) + 0.1 * 0.25 / (0.25 + 1e-8)).epsilon(1e-14));
  CHECK(m.p2(0, 0) == Approx(4.0 * (1 - 0.01 * 0.5) - 0.01 * 2.0 / (2.0 + 1e-8)).epsilon(1e-14));
  CHECK(m.p3[0] == 5.0);
  CHECK(m.p3[1] == 6.0);
  CHECK(opt.steps() == 1);
  CHECK(opt.group_states()[0].step == 1);
  CHECK(opt.group_states()[0].exp_avg[0] == Approx(0.1 * 0.5).epsilon(1e-15));
  CHECK(opt.group_states()[0].exp_avg_sq[1] == Approx(0.001 * 0.0625).epsilon(1e-15));
  CHECK(opt.group_states()[2].step == 0);
  CHECK(opt.group_states()[2].exp_avg.size() == 0);

  // Second step on "slow" with gradient -1 and lr factor 0.5 (lr 0.005):
  // m = 0.9 * 0.2 + 0.1 * (-1) = 0.08, v = 0.999 * 0.004 + 0.001 * 1 = 0.004996,
  // m_hat = 0.08 / 0.19, v_hat = 0.004996 / 0.001999.
  const double p2_after_1 = m.p2(0, 0);
  m.g2(0, 0) = -1.0;
  opt.step(m.store, 0.5);
  const double lr = 0.005;
  const double expected =
      p2_after_1 * (1 - lr * 0.5) - lr * (0.08 / 0.19) / (std::sqrt(0.004996 / 0.001999) + 1e-8);
  CHECK(m.p2(0, 0) == Approx(expected).epsilon(1e-13));
}

TEST_CASE("AdamW: many steps match a straightforward reference loop", "[optim]") {
  ThreeGroups m;
  lvla::Rng rng(21);
  for (auto& g : m.store.groups()) rng.fill_normal(g.value);
  const lvla::AdamWConfig cfg{0.8, 0.95, 1e-6};
  lvla::AdamW<double> opt(m.store, cfg);
  const lvla::LrSchedule sched = lvla::LrSchedule::cosine(3, 20, 0.1);

  // Reference: textbook AdamW per scalar, with a per-group step count t.
  struct Ref {
    std::vector<double> p, mm, vv;
    int t = 0;
  };
  std::vector<Ref> ref(3);
  for (std::size_t g = 0; g < 3; ++g) {
    const auto& v = m.store.groups()[g].value;
    ref[g].p.assign(v.data(), v.data() + v.size());
    ref[g].mm.assign(v.size(), 0.0);
    ref[g].vv.assign(v.size(), 0.0);
  }
  for (int s = 0; s < 20; ++s) {
    // "slow" is frozen for steps 5..9 and trains again afterwards.
    m.store.group("slow").options.frozen = (s >= 5 && s < 10);
    for (auto& g : m.store.groups()) rng.fill_normal(g.grad);
    const double factor = sched(s);
    opt.step(m.store, factor);
    for (std::size_t g = 0; g < 3; ++g) {
      const auto& grp = m.store.groups()[g];
      if (grp.options.frozen) continue;
      Ref& r = ref[g];
      r.t += 1;
      const double lr = grp.options.lr * factor, wd = grp.options.weight_decay;
      for (std::size_t i = 0; i < r.p.size(); ++i) {
        const double gi = grp.grad[static_cast<Index>(i)];
        r.p[i] = r.p[i] - lr * wd * r.p[i];
        r.mm[i] = cfg.beta1 * r.mm[i] + (1 - cfg.beta1) * gi;
        r.vv[i] = cfg.beta2 * r.vv[i] + (1 - cfg.beta2) * gi * gi;
        const double mhat = r.mm[i] / (1 - std::pow(cfg.beta1, r.t));
        const double vhat = r.vv[i] / (1 - std::pow(cfg.beta2, r.t));
        r.p[i] = r.p[i] - lr * mhat / (std::sqrt(vhat) + cfg.eps);
      }
    }
  }
  CHECK(opt.steps() == 20);
  CHECK(opt.group_states()[0].step == 20);
  CHECK(opt.group_states()[1].step == 15);
  CHECK(opt.group_states()[2].step == 0);
  for (std::size_t g = 0; g < 3; ++g)
    for (std::size_t i = 0; i < ref[g].p.size(); ++i)
      CHECK(m.store.groups()[g].value[static_cast<Index>(i)] == Approx(ref[g].p[i]).epsilon(1e-12));
}

TEST_CASE("AdamW: a group with an all-zero gradient is skipped; its first real update is a fresh optimizer's",
          "[optim]") {
  // "fast" receives no gradient for 7 steps while "slow" trains; then both get gradients. The
  // skipped group's weights, moments and step stay as they were, and its first update equals
  // bit for bit the one a fresh optimizer makes from the same weights and gradient.
  ThreeGroups m, fresh;
  lvla::Rng rng(5);
  for (auto& g : m.store.groups()) rng.fill_normal(g.value);
  for (std::size_t g = 0; g < 3; ++g) fresh.store.groups()[g].value = m.store.groups()[g].value;
  lvla::AdamW<double> opt(m.store), opt_fresh(fresh.store);
  const Eigen::VectorXd fast_before = m.store.group("fast").value;
  for (int s = 0; s < 7; ++s) {
    m.store.group("fast").grad.setZero();
    rng.fill_normal(m.store.group("slow").grad);
    opt.step(m.store);
  }
  CHECK(opt.steps() == 7);
  CHECK(opt.group_states()[0].step == 0);
  CHECK(opt.group_states()[0].exp_avg.size() == 0);
  CHECK(opt.group_states()[1].step == 7);
  CHECK(m.store.group("fast").value == fast_before);  // not even weight decay
  rng.fill_normal(m.store.group("fast").grad);
  fresh.store.group("fast").grad = m.store.group("fast").grad;
  fresh.store.group("slow").grad.setZero();
  opt.step(m.store);
  opt_fresh.step(fresh.store);
  CHECK(opt.group_states()[0].step == 1);
  CHECK(m.store.group("fast").value == fresh.store.group("fast").value);
  CHECK(opt.group_states()[0].exp_avg == opt_fresh.group_states()[0].exp_avg);
  CHECK(opt.group_states()[0].exp_avg_sq == opt_fresh.group_states()[0].exp_avg_sq);
  // one nonzero element is a gradient: the group updates (and its other elements decay)
  m.store.group("fast").grad.setZero();
  m.store.group("fast").grad[1] = 1e-30;
  const Eigen::VectorXd fast_mid = m.store.group("fast").value;
  opt.step(m.store);
  CHECK(opt.group_states()[0].step == 2);
  CHECK(m.store.group("fast").value != fast_mid);
  // the saved state keeps the skipped group's fresh start: a group without updates writes no tensors
  ThreeGroups skip;
  lvla::AdamW<double> opt_skip(skip.store);
  skip.store.group("fast").grad.setZero();
  skip.store.group("slow").grad.setOnes();
  opt_skip.step(skip.store);
  for (const auto& t : opt_skip.state_tensors()) CHECK(t.name.rfind("adamw.fast.", 0) != 0);
}

TEST_CASE("AdamW: a step gives the same bits on 1 and 2 threads", "[optim][threads]") {
  struct Restore {
    ~Restore() {
      lvla::set_num_threads(1);
      lvla::detail::parallel_min_flops() = 5e5;
    }
  } restore;
  lvla::detail::parallel_min_flops() = 0;  // split even these small groups
  // sizes that split into several element blocks (with and without a partial last one) and one
  // that does not, with and without weight decay
  for (const Index n : {Index(5000), Index(8192), Index(3)})
    for (const double wd : {0.0, 0.01}) {
      std::vector<std::vector<float>> results;
      for (const int threads : {1, 2}) {
        lvla::set_num_threads(threads);
        lvla::ParamStore<float> store;
        store.add_group("w", {1e-3, wd, false});
        lvla::MatMap<float> value{nullptr, 0, 0}, grad{nullptr, 0, 0};
        store.add("w", "w", n, 1, &value, &grad);
        store.finalize();
        lvla::Rng rng(3);
        rng.fill_normal(store.group("w").value);
        lvla::AdamW<float> opt(store);
        for (int s = 0; s < 3; ++s) {
          rng.fill_normal(store.group("w").grad);
          opt.step(store);
        }
        const auto& v = store.group("w").value;
        results.emplace_back(v.data(), v.data() + v.size());
      }
      INFO("n " << n << ", weight decay " << wd);
      CHECK(results[0] == results[1]);
    }
}

TEST_CASE("AdamW: saved state resumes training bit-identically", "[optim][io]") {
  TempDir dir;
  // Deterministic gradients: the distance to a target plus seeded noise for step s.
  auto fill_grads = [](lvla::ParamStore<float>& st, int s) {
    lvla::Rng noise(1000 + static_cast<std::uint64_t>(s));
    for (auto& g : st.groups()) {
      noise.fill_normal(g.grad, 0.1);
      g.grad += g.value - Eigen::VectorXf::Constant(g.size(), 0.5f);
    }
  };
  const lvla::LrSchedule sched = lvla::LrSchedule::cosine(2, 12);
  TinyModel<float> a(8);
  a.store.group("backbone").options.frozen = false;
  lvla::AdamW<float> opt_a(a.store);
  for (int s = 0; s < 12; ++s) {
    fill_grads(a.store, s);
    opt_a.step(a.store, sched(s));
  }

  TinyModel<float> b(8);
  b.store.group("backbone").options.frozen = false;
  {
    lvla::AdamW<float> opt_b(b.store);
    for (int s = 0; s < 5; ++s) {
      fill_grads(b.store, s);
      opt_b.step(b.store, sched(s));
    }
    lvla::save_params(dir.file("model.safetensors"), b.store);
    opt_b.save_state(dir.file("adamw.safetensors"), {{"run", "resume-test"}});
  }
  const lvla::SafetensorsContents st = lvla::safetensors_load(dir.file("adamw.safetensors"));
  CHECK(st.metadata.at("lvla.optimizer") == "adamw");
  CHECK(st.metadata.at("run") == "resume-test");
  CHECK(st.find("adamw.adapter.exp_avg")->dtype == Dtype::F32);
  CHECK(st.find("adamw.adapter.exp_avg")->shape == std::vector<std::uint64_t>{4});

  TinyModel<float> c(77);  // different initial values: everything must come from the files
  c.store.group("backbone").options.frozen = false;
  lvla::AdamW<float> opt_c(c.store);
  lvla::load_params(dir.file("model.safetensors"), c.store);
  opt_c.load_state(dir.file("adamw.safetensors"));
  CHECK(opt_c.steps() == 5);
  for (int s = static_cast<int>(opt_c.steps()); s < 12; ++s) {
    fill_grads(c.store, s);
    opt_c.step(c.store, sched(s));
  }
  for (std::size_t g = 0; g < 2; ++g) {
    for (Index i = 0; i < a.store.groups()[g].size(); ++i) {
      CHECK(bits_of(c.store.groups()[g].value[i]) == bits_of(a.store.groups()[g].value[i]));
      CHECK(bits_of(opt_c.group_states()[g].exp_avg_sq[i]) ==
            bits_of(opt_a.group_states()[g].exp_avg_sq[i]));
    }
  }
  CHECK(a.store.groups()[1].value != b.store.groups()[1].value);  // the resumed run did move on
}

TEST_CASE("AdamW: invalid configs, rates and states are errors", "[optim][bad-input]") {
  ThreeGroups m;
  CHECK_THROWS_WITH(lvla::AdamW<double>(m.store, {1.0, 0.999, 1e-8}), Contains("beta1"));
  CHECK_THROWS_WITH(lvla::AdamW<double>(m.store, {-0.1, 0.999, 1e-8}), Contains("beta1"));
  CHECK_THROWS_WITH(lvla::AdamW<double>(m.store, {0.9, 1.5, 1e-8}), Contains("beta2"));
  CHECK_THROWS_WITH(lvla::AdamW<double>(m.store, {0.9, 0.999, 0.0}), Contains("eps"));
  CHECK_THROWS_WITH(lvla::AdamW<double>(m.store, {0.9, 0.999, -1.0}), Contains("eps"));
  lvla::ParamStore<double> unfinalized;
  CHECK_THROWS_WITH(lvla::AdamW<double>(unfinalized), Contains("finalized"));

  lvla::AdamW<double> opt(m.store);
  CHECK_THROWS_WITH(opt.step(m.store, -1.0), Contains("lr_factor"));
  CHECK_THROWS_WITH(opt.step(m.store, std::nan("")), Contains("lr_factor"));
  m.store.group("slow").options.lr = -0.1;
  CHECK_THROWS_WITH(opt.step(m.store), Contains("'slow'") && Contains("lr"));
  m.store.group("slow").options.lr = 0.1;
  m.store.group("fast").options.weight_decay = -1.0;
  CHECK_THROWS_WITH(opt.step(m.store), Contains("'fast'") && Contains("weight_decay"));
  m.store.group("fast").options.weight_decay = 0.0;
  CHECK(opt.steps() == 0);  // nothing moved on a rejected call

  TinyModel<double> other;
  CHECK_THROWS_WITH(opt.step(other.store), Contains("groups"));

  // States that do not fit.
  for (auto& g : m.store.groups()) g.grad.setConstant(0.5);  // all-zero gradients would skip the groups
  opt.step(m.store);
  lvla::TensorDict state = opt.state_tensors();
  lvla::TensorDict no_step;
  for (const auto& t : state)
    if (t.name != "adamw.step") no_step.push_back(t);
  CHECK_THROWS_WITH(opt.load_state_tensors(no_step), Contains("'adamw.step'"));
  lvla::TensorDict partial;
  for (const auto& t : state)
    if (t.name != "adamw.fast.exp_avg_sq") partial.push_back(t);
  CHECK_THROWS_WITH(opt.load_state_tensors(partial), Contains("adamw.fast.exp_avg_sq"));
  lvla::TensorDict wrong_shape = state;
  for (auto& t : wrong_shape)
    if (t.name == "adamw.fast.exp_avg") {
      t.shape = {1};
      t.bytes.resize(8);
    }
  CHECK_THROWS_WITH(opt.load_state_tensors(wrong_shape),
                    Contains("'adamw.fast.exp_avg'") && Contains("[1]") && Contains("[2]"));
  lvla::TensorDict stranger = state;
  stranger.push_back(lvla::detail::i64_scalar("adamw.decoder.step", 1));
  CHECK_THROWS_WITH(opt.load_state_tensors(stranger), Contains("'adamw.decoder.step'"));
  // moments no optimizer writes: a NaN first moment, a negative second moment
  for (const char* name : {"adamw.fast.exp_avg", "adamw.fast.exp_avg_sq"}) {
    lvla::TensorDict poisoned = state;
    for (auto& t : poisoned)
      if (t.name == name) {
        REQUIRE(t.dtype == lvla::Dtype::F64);
        const double v = std::string(name) == "adamw.fast.exp_avg" ? std::nan("") : -1.0;
        std::memcpy(t.bytes.data(), &v, sizeof v);
      }
    CHECK_THROWS_WITH(opt.load_state_tensors(poisoned), Contains(std::string("'") + name + "'"));
  }
  // The failed loads left the state alone.
  CHECK(opt.steps() == 1);
  CHECK(opt.group_states()[0].step == 1);
}

TEST_CASE("clip_grad_norm scales trainable gradients to the given norm", "[optim]") {
  ThreeGroups m;
  m.g1 << 3.0, 4.0;
  m.g2(0, 0) = 12.0;
  m.g3 << 100.0, 100.0;  // frozen: not counted, not scaled
  CHECK(lvla::grad_global_norm(m.store) == Approx(13.0).epsilon(1e-15));
  CHECK(lvla::clip_grad_norm(m.store, 20.0) == Approx(13.0).epsilon(1e-15));
  CHECK(m.g1[0] == 3.0);  // below the bound: untouched

  CHECK(lvla::clip_grad_norm(m.store, 6.5) == Approx(13.0).epsilon(1e-15));
  CHECK(m.g1[0] == Approx(1.5).epsilon(1e-15));
  CHECK(m.g1[1] == Approx(2.0).epsilon(1e-15));
  CHECK(m.g2(0, 0) == Approx(6.0).epsilon(1e-15));
  CHECK(m.g3[0] == 100.0);
  CHECK(lvla::grad_global_norm(m.store) == Approx(6.5).epsilon(1e-14));
}

TEST_CASE("clip_grad_norm: invalid bounds and non-finite gradients", "[optim][bad-input]") {
  ThreeGroups m;
  m.g1 << 1.0, 1.0;
  CHECK_THROWS_WITH(lvla::clip_grad_norm(m.store, 0.0), Contains("max_norm"));
  CHECK_THROWS_WITH(lvla::clip_grad_norm(m.store, -1.0), Contains("max_norm"));
  CHECK_THROWS_WITH(lvla::clip_grad_norm(m.store, std::nan("")), Contains("max_norm"));
  m.g2(0, 0) = std::numeric_limits<double>::infinity();
  CHECK(std::isinf(lvla::clip_grad_norm(m.store, 1.0)));
  CHECK(m.g1[0] == 1.0);  // left alone so the caller can skip the step
  CHECK_THROWS_WITH(lvla::clip_grad_norm(m.store, 1.0, true), Contains("'slow'"));
}

TEST_CASE("LrSchedule: closed-form values of cosine with warmup, and constant", "[optim]") {
  const double pi = 3.14159265358979323846;
  const lvla::LrSchedule s = lvla::LrSchedule::cosine(10, 110, 0.1);
  CHECK(s(0) == 0.0);                                   // warmup start
  CHECK(s(5) == Approx(0.5).epsilon(1e-15));            // halfway through warmup
  CHECK(s(10) == Approx(1.0).epsilon(1e-15));           // warmup end
  CHECK(s(60) == Approx(0.1 + 0.9 * 0.5).epsilon(1e-15));  // cosine midpoint
  CHECK(s(35) == Approx(0.1 + 0.45 * (1 + std::cos(pi / 4))).epsilon(1e-14));
  CHECK(s(110) == Approx(0.1).epsilon(1e-15));          // end: the floor
  CHECK(s(1000) == Approx(0.1).epsilon(1e-15));
  CHECK(s(109) > 0.1);
  for (int i = 10; i < 110; ++i) CHECK(s(i + 1) <= s(i));

  const lvla::LrSchedule no_warmup = lvla::LrSchedule::cosine(0, 4);
  CHECK(no_warmup(0) == 1.0);
  CHECK(no_warmup(2) == Approx(0.5).epsilon(1e-15));
  CHECK(no_warmup(4) == 0.0);

  CHECK(lvla::LrSchedule::constant()(123) == 1.0);
  CHECK(lvla::LrSchedule::constant(0.25)(0) == 0.25);
}

TEST_CASE("LrSchedule: invalid arguments are errors", "[optim][bad-input]") {
  CHECK_THROWS_WITH(lvla::LrSchedule::cosine(20, 10), Contains("warmup_steps (20)") && Contains("10"));
  CHECK_THROWS_WITH(lvla::LrSchedule::cosine(-1, 10), Contains("warmup_steps"));
  CHECK_THROWS_WITH(lvla::LrSchedule::cosine(0, 0), Contains("total_steps"));
  CHECK_THROWS_WITH(lvla::LrSchedule::cosine(0, 10, 1.5), Contains("final_factor"));
  CHECK_THROWS_WITH(lvla::LrSchedule::cosine(0, 10, -0.1), Contains("final_factor"));
  CHECK_THROWS_WITH(lvla::LrSchedule::constant(2.0), Contains("factor"));
  CHECK_THROWS_WITH(lvla::LrSchedule::cosine(1, 10).factor(-1), Contains("step"));
}
