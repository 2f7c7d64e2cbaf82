// Tests of lvla's core: errors, the seeded RNG, the parameter store and the GEMM wrapper.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <set>
#include <vector>

#include "lvla/core/core.hpp"

using namespace lvla;

TEST_CASE("Rng: same seed gives the same stream, different seeds differ", "[core]") {
  Rng a(42), b(42), c(43);
  bool differs = false;
  for (int i = 0; i < 1000; ++i) {
    const std::uint64_t x = a.next_u64();
    REQUIRE(x == b.next_u64());
    differs = differs || (x != c.next_u64());
  }
  REQUIRE(differs);
}

TEST_CASE("Rng: the stream is fixed across platforms for a seed", "[core]") {
  // xoshiro256** seeded by splitmix64(0): the first outputs are a property of the algorithm;
  // recomputed here from the published splitmix64 / xoshiro256** definitions.
  auto splitmix = [](std::uint64_t& x) {
    std::uint64_t z = (x += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  };
  std::uint64_t seed = 0, s[4];
  for (auto& w : s) w = splitmix(seed);
  auto rotl = [](std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); };
  Rng rng(0);
  for (int i = 0; i < 5; ++i) {
    const std::uint64_t expect = rotl(s[1] * 5, 7) * 9;
    const std::uint64_t t = s[1] << 17;
    s[2] ^= s[0]; s[3] ^= s[1]; s[1] ^= s[2]; s[0] ^= s[3]; s[2] ^= t; s[3] = rotl(s[3], 45);
    REQUIRE(rng.next_u64() == expect);
  }
}

TEST_CASE("Rng: moments of uniform, normal, gamma and beta draws", "[core]") {
  Rng rng(7);
  const int n = 200000;
  double su = 0, su2 = 0, sn = 0, sn2 = 0, sg = 0, sg2 = 0, sb = 0, sb2 = 0;
  for (int i = 0; i < n; ++i) {
    const double u = rng.uniform();
    REQUIRE(u >= 0.0);
    REQUIRE(u < 1.0);
    su += u; su2 += u * u;
    const double z = rng.normal();
    sn += z; sn2 += z * z;
    const double g = rng.gamma(2.5);
    sg += g; sg2 += g * g;
    const double b = rng.beta(1.5, 1.0);
    sb += b; sb2 += b * b;
  }
  auto var = [&](double s, double s2) { return s2 / n - (s / n) * (s / n); };
  // standard errors are ~ sd / sqrt(n) ~ 0.002 * sd; the tolerances are about 5 of them
  CHECK(su / n == Approx(0.5).margin(0.003));
  CHECK(var(su, su2) == Approx(1.0 / 12).margin(0.002));
  CHECK(sn / n == Approx(0.0).margin(0.012));
  CHECK(var(sn, sn2) == Approx(1.0).margin(0.015));
  CHECK(sg / n == Approx(2.5).margin(0.02));
  CHECK(var(sg, sg2) == Approx(2.5).margin(0.06));
  // Beta(1.5, 1): mean a/(a+b) = 0.6, variance ab/((a+b)^2 (a+b+1)) = 1.5/21.875
  CHECK(sb / n == Approx(0.6).margin(0.003));
  CHECK(var(sb, sb2) == Approx(1.5 / 21.875).margin(0.002));
}

TEST_CASE("Rng: gamma with shape below one, categorical, integers and shuffles", "[core]") {
  Rng rng(11);
  const int n = 100000;
  double sg = 0;
  for (int i = 0; i < n; ++i) sg += rng.gamma(0.5);
  CHECK(sg / n == Approx(0.5).margin(0.015));
  std::vector<double> w{1.0, 0.0, 3.0};
  std::vector<int> counts(3, 0);
  for (int i = 0; i < n; ++i) ++counts[rng.categorical(w)];
  CHECK(counts[1] == 0);
  CHECK(counts[0] / double(n) == Approx(0.25).margin(0.01));
  std::vector<int> ints(7, 0);
  for (int i = 0; i < 70000; ++i) ++ints[rng.uniform_int(7)];
  for (int c : ints) CHECK(c == Approx(10000).margin(500));
  std::vector<std::size_t> p = rng.permutation(50);
  std::set<std::size_t> seen(p.begin(), p.end());
  CHECK(seen.size() == 50);
  CHECK(*seen.rbegin() == 49);
}

TEST_CASE("Rng: fork gives independent reproducible streams and state round-trips", "[core]") {
  Rng base(5);
  Rng f1 = base.fork(1), f1b = base.fork(1), f2 = base.fork(2);
  REQUIRE(f1.next_u64() == f1b.next_u64());
  REQUIRE(f1.next_u64() != f2.next_u64());
  Rng r(9);
  r.normal();
  Rng::State st = r.state();
  const double a = r.normal(), b = r.uniform();
  r.set_state(st);
  REQUIRE(r.normal() == a);
  REQUIRE(r.uniform() == b);
}

TEST_CASE("Rng: invalid distribution parameters throw", "[core][bad-input]") {
  Rng rng(1);
  REQUIRE_THROWS_AS(rng.uniform_int(0), Error);
  REQUIRE_THROWS_AS(rng.beta(0.0, 1.0), Error);
  REQUIRE_THROWS_AS(rng.beta(1.0, std::numeric_limits<double>::infinity()), Error);
  REQUIRE_THROWS_AS(rng.gamma(-1.0), Error);
  REQUIRE_THROWS_AS(rng.normal(0.0, -1.0), Error);
  REQUIRE_THROWS_AS(rng.uniform(2.0, 1.0), Error);
  std::vector<double> zeros{0.0, 0.0};
  REQUIRE_THROWS_AS(rng.categorical(zeros), Error);
  std::vector<double> neg{1.0, -1.0};
  REQUIRE_THROWS_AS(rng.categorical(neg), Error);
}

TEST_CASE("ParamStore: views point into one flat buffer per group", "[core]") {
  ParamStore<float> store;
  store.add_group("backbone", {1e-3, 0.0, true});
  store.add_group("adapter", {1e-2, 0.1, false});
  MatMap<float> w = empty_map<float>(), dw = empty_map<float>(), a = empty_map<float>(), da = empty_map<float>();
  VecMap<float> b(nullptr, 0), db(nullptr, 0);
  store.add("backbone", "layer.weight", 3, 4, &w, &dw);
  store.add("backbone", "layer.bias", 3, &b, &db);
  store.add("adapter", "layer.lora_A.weight", 2, 4, &a, &da);
  store.finalize();
  REQUIRE(store.count("backbone") == 15);
  REQUIRE(store.count("adapter") == 8);
  REQUIRE(store.count_trainable() == 8);
  REQUIRE(store.count_all() == 23);
  w(1, 2) = 5.0f;
  b(2) = 7.0f;
  a(1, 3) = -1.0f;
  const auto& bb = store.group("backbone");
  REQUIRE(bb.value[1 * 4 + 2] == 5.0f);
  REQUIRE(bb.value[12 + 2] == 7.0f);
  REQUIRE(store.group("adapter").value[1 * 4 + 3] == -1.0f);
  dw(0, 0) = 3.0f;
  REQUIRE(store.group("backbone").grad[0] == 3.0f);
  REQUIRE(store.value("layer.bias")(0, 2) == 7.0f);
  store.zero_grad();
  REQUIRE(dw(0, 0) == 0.0f);
  const ParamTensorInfo* info = store.find("layer.bias");
  REQUIRE(info != nullptr);
  REQUIRE(info->is_vector);
  REQUIRE(info->offset == 12);
}

TEST_CASE("ParamStore: copy_values_from copies a same-layout store and rejects others", "[core]") {
  auto build = [](ParamStore<double>& s, MatMap<double>& w, Index cols) {
    s.add_group("g");
    s.add("g", "w", 2, cols, &w, nullptr);
    s.finalize();
  };
  ParamStore<double> s1, s2, s3;
  MatMap<double> w1 = empty_map<double>(), w2 = empty_map<double>(), w3 = empty_map<double>();
  build(s1, w1, 3);
  build(s2, w2, 3);
  build(s3, w3, 4);
  w1.setConstant(2.5);
  s2.copy_values_from(s1);
  REQUIRE(w2(1, 2) == 2.5);
  REQUIRE_THROWS_AS(s3.copy_values_from(s1), Error);
}

TEST_CASE("ParamStore: invalid registrations throw", "[core][bad-input]") {
  ParamStore<float> store;
  MatMap<float> w = empty_map<float>();
  REQUIRE_THROWS_AS(store.add("missing", "w", 2, 2, &w, nullptr), Error);
  store.add_group("g");
  REQUIRE_THROWS_AS(store.add("g", "w", 0, 2, &w, nullptr), Error);
  REQUIRE_THROWS_AS(store.add("g", "", 2, 2, &w, nullptr), Error);
  store.add("g", "w", 2, 2, &w, nullptr);
  REQUIRE_THROWS_AS(store.add("g", "w", 2, 2, &w, nullptr), Error);
  REQUIRE_THROWS_AS(store.add_group("bad", {-1.0, 0.0, false}), Error);
  REQUIRE_THROWS_AS(store.value("w"), Error);  // not finalized yet
  store.finalize();
  REQUIRE_THROWS_AS(store.finalize(), Error);
  REQUIRE_THROWS_AS(store.value("nope"), Error);
  REQUIRE_THROWS_AS(store.group("nope"), Error);
}

TEST_CASE("gemm equals Eigen's product for every transposition, on blocks too", "[core]") {
  Rng rng(3);
  GemmWorkspace<double> ws;
  for (int ta = 0; ta < 2; ++ta)
    for (int tb = 0; tb < 2; ++tb)
      for (Index m : {1, 5, 80}) {
        const Index k = 37, n = 29;
        Mat<double> a(ta ? k : m, ta ? m : k), b(tb ? n : k, tb ? k : n), c(m, n);
        rng.fill_normal(a);
        rng.fill_normal(b);
        rng.fill_normal(c);
        const Mat<double> opa = ta ? Mat<double>(a.transpose()) : a;
        const Mat<double> opb = tb ? Mat<double>(b.transpose()) : b;
        const Mat<double> expect = 0.5 * c + 2.0 * opa * opb;
        gemm(ta != 0, tb != 0, 2.0, a, b, 0.5, c, ws);
        CHECK((c - expect).norm() <= 1e-12 * expect.norm());
      }
  Mat<double> big(10, 12), a(4, 5), b(5, 3);
  big.setZero();
  rng.fill_normal(a);
  rng.fill_normal(b);
  gemm(false, false, 1.0, a, b, 0.0, big.block(2, 4, 4, 3), ws);
  CHECK((big.block(2, 4, 4, 3) - a * b).norm() < 1e-12);
  CHECK(big.block(0, 0, 2, 12).norm() == 0.0);
}

TEST_CASE("gemm: a row of C has the same bits whatever the other rows (batch invariance)", "[core]") {
  // Eigen's kernel computes a last, partial group of rows in another loop; gemm pads to whole
  // groups, so the first m rows of a product of 41 rows equal the product of those m rows alone.
  Rng rng(8);
  GemmWorkspace<float> ws, ws_part;
  REQUIRE(gemm_row_group<float>() >= 2);
  for (int ta = 0; ta < 2; ++ta)
    for (int tb = 0; tb < 2; ++tb)
      for (Index k : {8, 37, 300})
        for (Index n : {7, 16, 29}) {
          const Index rows = 41;
          Mat<float> a(ta ? k : rows, ta ? rows : k), b(tb ? n : k, tb ? k : n), full(rows, n);
          rng.fill_normal(a);
          rng.fill_normal(b);
          gemm(ta != 0, tb != 0, 1.0f, a, b, 0.0f, full, ws);
          int differing = 0;
          for (Index m = 1; m <= rows; ++m) {
            Mat<float> part(m, n);
            if (ta)
              gemm(true, tb != 0, 1.0f, a.leftCols(m), b, 0.0f, part, ws_part);
            else
              gemm(false, tb != 0, 1.0f, a.topRows(m), b, 0.0f, part, ws_part);
            if (part != full.topRows(m)) ++differing;
          }
          INFO("trans_a " << ta << " trans_b " << tb << " k " << k << " n " << n);
          CHECK(differing == 0);
        }
}

TEST_CASE("gemm on several threads gives the single thread's bits", "[core][threads]") {
  Rng rng(9);
  struct Restore {
    ~Restore() { set_num_threads(1); }
  } restore;
  for (int ta = 0; ta < 2; ++ta)
    for (Index m : {5, 41, 300}) {
      const Index k = 200, n = 96;
      Mat<float> a(ta ? k : m, ta ? m : k), b(k, n), one(m, n), many(m, n);
      rng.fill_normal(a);
      rng.fill_normal(b);
      GemmWorkspace<float> ws;
      set_num_threads(1);
      gemm(ta != 0, false, 1.0f, a, b, 0.0f, one, ws);
      for (int t : {2, 3, 7}) {
        set_num_threads(t);
        gemm(ta != 0, false, 1.0f, a, b, 0.0f, many, ws);
        INFO("trans_a " << ta << ", rows " << m << ", threads " << t);
        CHECK(many == one);
      }
    }
  CHECK_THROWS_WITH(set_num_threads(0), Catch::Contains("1 to 256"));
  CHECK_THROWS_WITH(set_num_threads(257), Catch::Contains("1 to 256"));
  set_num_threads(2);
  CHECK(num_threads() == (threads_supported() ? 2 : 1));
}

TEST_CASE("gemm allocates nothing once its workspace has seen the shape", "[core]") {
  Rng rng(4);
  GemmWorkspace<float> ws;
  Mat<float> a(80, 256), w(256, 256), c(80, 256), odd_a(9, 256), odd_c(9, 256);
  rng.fill_normal(a);
  rng.fill_normal(w);
  rng.fill_normal(odd_a);
  gemm(false, true, 1.0f, a, w, 0.0f, c, ws);  // warm-up sizes the packing buffers
  gemm(false, true, 1.0f, odd_a, w, 0.0f, odd_c, ws);  // and the padding of a partial row group
  Eigen::internal::set_is_malloc_allowed(false);
  bool threw = false;
  try {
    gemm(false, true, 1.0f, a, w, 0.0f, c, ws);
    gemm(false, true, 1.0f, a, w, 1.0f, c, ws);
    gemm(false, true, 1.0f, odd_a, w, 0.5f, odd_c, ws);
  } catch (...) {
    threw = true;
  }
  Eigen::internal::set_is_malloc_allowed(true);
  REQUIRE_FALSE(threw);
  // and Eigen's own product would have allocated here (the reason gemm exists)
  Mat<float> plain(80, 256);
  Eigen::internal::set_is_malloc_allowed(false);
  bool eigen_allocates = false;
  try {
    plain.noalias() = a * w.transpose();
  } catch (...) {
    eigen_allocates = true;
  }
  Eigen::internal::set_is_malloc_allowed(true);
  CHECK(eigen_allocates);
}

TEST_CASE("gemm rejects mismatched shapes", "[core][bad-input]") {
  GemmWorkspace<float> ws;
  Mat<float> a(3, 4), b(5, 2), c(3, 2);
  a.setOnes();
  b.setOnes();
  REQUIRE_THROWS_AS(gemm(false, false, 1.0f, a, b, 0.0f, c, ws), Error);
  Mat<float> b2(4, 2), c2(3, 3);
  b2.setOnes();
  REQUIRE_THROWS_AS(gemm(false, false, 1.0f, a, b2, 0.0f, c2, ws), Error);
}

TEST_CASE("check helpers name the argument, the expected and the actual value", "[core][bad-input]") {
  try {
    check_shape("policy: state", 2, 5, 2, 7);
    FAIL("no throw");
  } catch (const Error& e) {
    const std::string msg = e.what();
    CHECK(msg.find("policy: state") != std::string::npos);
    CHECK(msg.find("(2, 7)") != std::string::npos);
    CHECK(msg.find("(2, 5)") != std::string::npos);
  }
  REQUIRE_THROWS_AS(check_positive("rank", 0), Error);
  REQUIRE_THROWS_AS(check_non_negative("lambda", -0.5), Error);
  REQUIRE_NOTHROW(check_non_negative("lambda", 0.0));
}

namespace {
enum class CoreTestColour { Red, Green, Blue };
constexpr lvla::EnumName<CoreTestColour> kCoreTestColourNames[] = {
    {CoreTestColour::Red, "red"}, {CoreTestColour::Green, "green"}, {CoreTestColour::Green, "verde"},
    {CoreTestColour::Blue, "blue"}};
}  // namespace

TEST_CASE("enum names: one table gives both directions, aliases and a clear error", "[core][bad-input]") {
  using lvla::enum_from_name;
  using lvla::enum_name;
  for (CoreTestColour c : {CoreTestColour::Red, CoreTestColour::Green, CoreTestColour::Blue})
    CHECK(enum_from_name(kCoreTestColourNames, enum_name(kCoreTestColourNames, c, "colour"), "colour") == c);
  CHECK(std::string(enum_name(kCoreTestColourNames, CoreTestColour::Green, "colour")) == "green");  // the first name
  CHECK(enum_from_name(kCoreTestColourNames, "verde", "colour") == CoreTestColour::Green);             // an alias
  CHECK_THROWS_WITH(enum_from_name(kCoreTestColourNames, "Red", "colour"),
                    Catch::Contains("unknown colour 'Red' (red, green, verde, blue)"));
  CHECK_THROWS_WITH(enum_name(kCoreTestColourNames, static_cast<CoreTestColour>(7), "colour"),
                    Catch::Contains("invalid colour value 7"));
}

TEST_CASE("Rng: beta draws with shapes below 1 stay in [0, 1], down to shapes whose gamma draws underflow",
          "[core]") {
  // Beta(a, b) with a, b << 1 puts its mass near 0 and 1 (mean a / (a + b)); x / (x + y) of the
  // gamma draws was 0 / 0 = NaN here, as both underflow to 0
  Rng rng(11);
  for (const double a : {0.002, 0.05, 0.5}) {
    const double b = 2.0 * a;
    const int n = 40000;
    double sum = 0;
    for (int i = 0; i < n; ++i) {
      const double x = rng.beta(a, b);
      REQUIRE(x >= 0.0);
      REQUIRE(x <= 1.0);
      sum += x;
    }
    // mean 1/3 for every a; the variance is below 1/4, so the standard error is below 0.0025
    INFO("a " << a);
    CHECK(sum / n == Approx(1.0 / 3.0).margin(0.0125));
  }
  // mixed shapes: Beta(0.3, 3) has mean 0.3 / 3.3
  double sum = 0;
  for (int i = 0; i < 40000; ++i) sum += rng.beta(0.3, 3.0);
  CHECK(sum / 40000 == Approx(0.3 / 3.3).margin(0.005));
}
