// Unit tests of the replay module ([replay]): algorithm R survival probabilities and the per-task
// selection of eq. 8 checked statistically under fixed seeds, mini-batch sampling, checkpoint and
// resume, prefix-cache precisions with their measured errors, exact byte counts, safetensors
// files ([io]) and invalid input ([bad-input]). Expected values are derived in the comments.
#include <catch2/catch.hpp>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <set>
#include <string>
#include <vector>

#include "lvla/core/rng.hpp"
#include "lvla/io/safetensors.hpp"
#include "lvla/io/replay_io.hpp"
#include "lvla/replay/replay.hpp"

namespace fs = std::filesystem;
using Catch::Contains;
using lvla::CachePrecision;
using lvla::Index;
using lvla::Mat;
using lvla::PrefixCacheEntry;
using lvla::RawSampleEntry;
using lvla::ReservoirBuffer;
using lvla::Rng;
using lvla::Vec;

namespace {

// A fresh directory under the system temp dir, removed on scope exit.
struct ScratchDir {
  fs::path path;
  ScratchDir() {
    static int serial = 0;
    path = fs::temp_directory_path() /
           ("lvla_test_replay_" + std::to_string(::getpid()) + "_" + std::to_string(++serial));
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~ScratchDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
  std::string file(const std::string& name) const { return (path / name).string(); }
  std::size_t count() const {
    return static_cast<std::size_t>(std::distance(fs::directory_iterator(path), fs::directory_iterator()));
  }
};

// A prefix-cache entry with random values: h_pre (T, C), state (3), actions (2, 3), context (5);
// the last token is padding.
template <class S>
PrefixCacheEntry<S> random_entry(Rng& rng, std::int64_t task, CachePrecision p, Index T = 4, Index C = 8) {
  Mat<S> h(T, C), actions(2, 3);
  Vec<S> state(3), context(5);
  rng.fill_normal(h);
  rng.fill_normal(actions);
  rng.fill_normal(state);
  rng.fill_normal(context);
  std::vector<std::uint8_t> mask(static_cast<std::size_t>(T), 1);
  mask.back() = 0;
  return lvla::make_prefix_cache_entry<S>(h, mask, state, actions, context, task, p);
}

template <class S>
RawSampleEntry<S> random_raw(Rng& rng, std::int64_t task, Index cameras = 2, Index H = 6, Index W = 5) {
  std::vector<lvla::RgbImage> images;
  for (Index k = 0; k < cameras; ++k) {
    lvla::RgbImage im = lvla::make_rgb_image(H, W);
    for (auto& p : im.pixels) p = static_cast<std::uint8_t>(rng.uniform_int(256));
    images.push_back(im);
  }
  std::vector<std::int32_t> ids(7);
  for (auto& id : ids) id = static_cast<std::int32_t>(rng.uniform_int(1000));
  Vec<S> state(3);
  Mat<S> actions(2, 3);
  rng.fill_normal(state);
  rng.fill_normal(actions);
  return lvla::make_raw_sample_entry<S>(images, ids, state, actions, task);
}

template <class S>
void require_same(const PrefixCacheEntry<S>& a, const PrefixCacheEntry<S>& b) {
  REQUIRE(a.shape() == b.shape());
  CHECK(a.h_pre.data == b.h_pre.data);
  CHECK(a.h_pre.scale == b.h_pre.scale);
  CHECK(a.prefix_mask == b.prefix_mask);
  CHECK(a.state == b.state);
  CHECK(a.actions == b.actions);
  CHECK(a.context == b.context);
  CHECK(a.task_id == b.task_id);
}

}  // namespace

// ---- algorithm R --------------------------------------------------------------------------------

TEST_CASE("reservoir: fills in order, then keeps the offer count across tasks", "[replay]") {
  Rng rng(1);
  ReservoirBuffer<int> buf(3);
  CHECK(buf.capacity() == 3);
  CHECK(buf.empty());
  for (int i = 0; i < 3; ++i) CHECK(buf.offer_slot(i, rng) == i);  // the first M always kept
  CHECK(buf.items() == std::vector<int>{0, 1, 2});
  std::size_t kept = 0;
  for (int i = 3; i < 100; ++i) kept += buf.offer(i, rng) ? 1 : 0;
  CHECK(buf.size() == 3);
  CHECK(buf.offered() == 100);
  // Offer i (0-based) is kept with probability 3 / (i + 1): expected kept = sum_{i=3}^{99} 3/(i+1)
  // = 3 (H_100 - H_3) = 3 (5.1874 - 1.8333) = 10.06; any run keeps between 1 and 97.
  CHECK(kept >= 1);
  CHECK(kept < 97);
  buf.clear();
  CHECK(buf.size() == 0);
  CHECK(buf.offered() == 0);
  CHECK(buf.capacity() == 3);
}

TEST_CASE("reservoir: every offered item survives with probability M / n", "[replay]") {
  // M = 5 slots, n = 20 offers, 20000 seeded trials. Each survival count is Binomial(20000, 0.25):
  // sd = sqrt(20000 * 0.25 * 0.75) = 61.2. With 20 items a 5-sd bound fails by chance with
  // probability < 20 * 5.7e-7 ~ 1e-5. Because exactly M items survive every trial, the vector of
  // counts has covariance 20000 p (1-p) n/(n-1) (I - 11^T/n), so X = sum z_i^2 follows
  // (20/19) chi2(19): mean 20, 99.9% quantile (20/19) * 43.82 = 46.1.
  const std::size_t M = 5, n = 20, trials = 20000;
  std::vector<double> count(n, 0.0);
  Rng rng(20240611);
  for (std::size_t trial = 0; trial < trials; ++trial) {
    ReservoirBuffer<std::size_t> buf(M);
    for (std::size_t i = 0; i < n; ++i) buf.offer(i, rng);
    REQUIRE(buf.size() == M);
    for (std::size_t item : buf.items()) count[item] += 1.0;
  }
  const double p = static_cast<double>(M) / n;
  const double sd = std::sqrt(trials * p * (1.0 - p));
  double chi2 = 0.0, worst = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    const double z = (count[i] - trials * p) / sd;
    chi2 += z * z;
    worst = std::max(worst, std::fabs(z));
    INFO("item " << i << " survived " << count[i] / trials << " (expected " << p << ")");
    CHECK(std::fabs(z) < 5.0);
  }
  CAPTURE(chi2, worst);
  CHECK(chi2 < 46.1);
  // An item-biased reservoir (e.g. keeping only the first M) would put chi2 in the thousands.
  CHECK(count[0] / trials == Approx(p).margin(5.0 * sd / trials));
  CHECK(count[n - 1] / trials == Approx(p).margin(5.0 * sd / trials));
}

TEST_CASE("reservoir: eq. 8 over a task stream, selection then reservoir", "[replay]") {
  // Four tasks with |Omega_t| = 30, 8, 50, 20 and quota c_t = 10: min(c_t, |Omega_t|) =
  // 10, 8, 10, 10 samples are offered, n = 38, into M = 12 slots. A sample j of task t is in the
  // final buffer with probability (min(c_t, |Omega_t|) / |Omega_t|) * (M / n):
  //   task 0: (10/30)(12/38) = 0.1053, task 1: 1 * 12/38 = 0.3158, task 2: (10/50)(12/38) = 0.0632,
  //   task 3: (10/20)(12/38) = 0.1579.
  // 10000 trials; each frequency is checked within 5 binomial sd (108 samples: a chance failure
  // has probability < 108 * 5.7e-7 ~ 6e-5).
  const std::vector<std::size_t> pools = {30, 8, 50, 20};
  const std::size_t quota = 10, M = 12, trials = 10000;
  std::vector<std::vector<double>> count(pools.size());
  for (std::size_t t = 0; t < pools.size(); ++t) count[t].assign(pools[t], 0.0);
  std::vector<double> per_task(pools.size(), 0.0);
  Rng rng(77);
  for (std::size_t trial = 0; trial < trials; ++trial) {
    ReservoirBuffer<std::pair<std::size_t, std::size_t>> buf(M);
    for (std::size_t t = 0; t < pools.size(); ++t)
      buf.add_task(pools[t], quota, rng, [t](std::size_t j) { return std::make_pair(t, j); });
    REQUIRE(buf.offered() == 38);
    REQUIRE(buf.size() == M);
    for (const auto& item : buf.items()) {
      count[item.first][item.second] += 1.0;
      per_task[item.first] += 1.0;
    }
  }
  const double n = 38.0;
  for (std::size_t t = 0; t < pools.size(); ++t) {
    const double selected = static_cast<double>(std::min(quota, pools[t]));
    const double p = selected / pools[t] * (M / n);
    const double sd = std::sqrt(p * (1.0 - p) / trials);
    for (std::size_t j = 0; j < pools[t]; ++j) {
      INFO("task " << t << " sample " << j << ": " << count[t][j] / trials << " vs " << p);
      CHECK(std::fabs(count[t][j] / trials - p) < 5.0 * sd);
    }
    // Expected share of the buffer from task t: M * selected / n (e.g. task 1: 12 * 8 / 38 = 2.53).
    CHECK(per_task[t] / trials == Approx(M * selected / n).epsilon(0.02));
  }
}

TEST_CASE("reservoir: per-task selection draws distinct samples uniformly", "[replay]") {
  // quota 3 of a pool of 10: each index is selected with probability 0.3; over 20000 trials
  // sd = sqrt(0.3 * 0.7 / 20000) = 0.0032, checked within 5 sd for each of the 10 indices.
  Rng rng(5);
  std::vector<double> freq(10, 0.0);
  for (int trial = 0; trial < 20000; ++trial) {
    const std::vector<std::size_t> s = lvla::replay_select_indices(10, 3, rng);
    REQUIRE(s.size() == 3);
    REQUIRE(std::set<std::size_t>(s.begin(), s.end()).size() == 3);
    for (std::size_t i : s) {
      REQUIRE(i < 10);
      freq[i] += 1.0 / 20000;
    }
  }
  for (double f : freq) CHECK(std::fabs(f - 0.3) < 5.0 * std::sqrt(0.3 * 0.7 / 20000));
  // A pool smaller than the quota is taken whole.
  const std::vector<std::size_t> all = lvla::replay_select_indices(4, 50, rng);
  CHECK(std::set<std::size_t>(all.begin(), all.end()) == std::set<std::size_t>{0, 1, 2, 3});
}

TEST_CASE("reservoir: mini-batches with and without replacement", "[replay]") {
  Rng rng(9);
  ReservoirBuffer<int> buf(10);
  for (int i = 0; i < 10; ++i) buf.offer(i, rng);
  // Without replacement: k distinct slots; each slot appears with probability k / size = 0.4.
  // With replacement: each draw is uniform over 10 slots (p = 0.1 per draw). 5000 batches of 4:
  // sd of a slot's frequency is sqrt(0.4 * 0.6 / 5000) = 0.0069 and sqrt(0.1 * 0.9 / 20000) = 0.0021.
  std::vector<double> without(10, 0.0), with(10, 0.0);
  bool duplicate_seen = false;
  for (int b = 0; b < 5000; ++b) {
    const std::vector<std::size_t> s = buf.sample(4, rng);
    REQUIRE(std::set<std::size_t>(s.begin(), s.end()).size() == 4);
    for (std::size_t i : s) without[i] += 1.0 / 5000;
    const std::vector<std::size_t> r = buf.sample(4, rng, lvla::ReplaySampling::WithReplacement);
    REQUIRE(r.size() == 4);
    duplicate_seen = duplicate_seen || std::set<std::size_t>(r.begin(), r.end()).size() < 4;
    for (std::size_t i : r) with[i] += 1.0 / 20000;
  }
  for (int i = 0; i < 10; ++i) {
    CHECK(std::fabs(without[i] - 0.4) < 5.0 * std::sqrt(0.4 * 0.6 / 5000));
    CHECK(std::fabs(with[i] - 0.1) < 5.0 * std::sqrt(0.1 * 0.9 / 20000));
  }
  // P(no duplicate in 4 draws of 10) = 10*9*8*7 / 10^4 = 0.504; over 5000 batches one appears.
  CHECK(duplicate_seen);
  // The whole buffer without replacement is a permutation; with replacement k may exceed size.
  const std::vector<std::size_t> perm = buf.sample(10, rng);
  CHECK(std::set<std::size_t>(perm.begin(), perm.end()).size() == 10);
  CHECK(buf.sample(25, rng, lvla::ReplaySampling::WithReplacement).size() == 25);
}

TEST_CASE("reservoir: checkpoint and resume continue the same stream", "[replay]") {
  // Uninterrupted: 200 offers. Interrupted: 70 offers, checkpoint (state, items, rng), restore
  // into a new buffer with a new Rng, 130 more offers. Both must end with the same slots.
  Rng rng_a(31);
  ReservoirBuffer<int> a(16);
  for (int i = 0; i < 200; ++i) a.offer(i, rng_a);

  Rng rng_b(31);
  ReservoirBuffer<int> b(16);
  for (int i = 0; i < 70; ++i) b.offer(i, rng_b);
  const lvla::ReservoirState st = b.state();
  const std::vector<int> items = b.items();
  const Rng::State rs = rng_b.state();

  ReservoirBuffer<int> c(1);
  c.restore(st, items);
  Rng rng_c(0);
  rng_c.set_state(rs);
  CHECK(c.capacity() == 16);
  CHECK(c.offered() == 70);
  for (int i = 70; i < 200; ++i) c.offer(i, rng_c);
  CHECK(c.items() == a.items());
  CHECK(c.offered() == 200);
  // The stream did evict: the buffer is not simply the first 16 offers.
  CHECK(a.items() != std::vector<int>{0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15});
}

// ---- entries, precision and bytes ----------------------------------------------------------------

TEST_CASE("prefix cache: storage precisions and the error each introduces", "[replay]") {
  // Gaussian-like prefix tokens with a different scale per token (exp(N(0,1))), as token norms of
  // a transformer vary: T = 64 tokens of C = 128 values, in double so the error is the storage's.
  Rng rng(2024);
  const Index T = 64, C = 128;
  Mat<double> h(T, C);
  rng.fill_normal(h);
  for (Index t = 0; t < T; ++t) h.row(t) *= std::exp(rng.normal());
  std::vector<std::uint8_t> mask(T, 1);
  Vec<double> state = Vec<double>::Ones(3), context = Vec<double>::Zero(2);
  Mat<double> actions = Mat<double>::Ones(2, 3);

  auto errors = [&](CachePrecision p, double& max_rel, double& mean_rel, double& max_tok, double& frob) {
    const PrefixCacheEntry<double> e = lvla::make_prefix_cache_entry<double>(h, mask, state, actions, context, 0, p);
    const Mat<double> d = e.decode_h_pre();
    REQUIRE(d.rows() == T);
    REQUIRE(d.cols() == C);
    max_rel = mean_rel = max_tok = 0.0;
    double err2 = 0.0, x2 = 0.0;
    for (Index t = 0; t < T; ++t) {
      double amax = 0.0;
      for (Index j = 0; j < C; ++j) amax = std::max(amax, std::fabs(h(t, j)));
      for (Index j = 0; j < C; ++j) {
        const double err = std::fabs(d(t, j) - h(t, j));
        max_rel = std::max(max_rel, err / std::fabs(h(t, j)));
        mean_rel += err / std::fabs(h(t, j)) / static_cast<double>(T * C);
        max_tok = std::max(max_tok, err / amax);
        err2 += err * err;
        x2 += h(t, j) * h(t, j);
      }
    }
    frob = std::sqrt(err2 / x2);
  };
  double max_rel, mean_rel, max_tok, frob;

  errors(CachePrecision::F64, max_rel, mean_rel, max_tok, frob);
  CHECK(max_rel == 0.0);  // lossless

  errors(CachePrecision::F32, max_rel, mean_rel, max_tok, frob);
  CAPTURE(max_rel, mean_rel);
  CHECK(max_rel <= std::ldexp(1.0, -24));  // one round to nearest with a 24-bit significand
  CHECK(max_rel > 0.0);

  // BF16 keeps 8 significand bits (7 stored): round to nearest even gives relative error <= half
  // an ulp of [1, 2), 2^-8 = 0.00391. The mean is 2^-9 E[1/m] over the mantissa m in [1, 2):
  // 0.00141 for log-uniform m, while truncation would give twice that (0.0028); with 8192
  // values the sample mean is within ~1e-5 of its expectation, so 0.002 separates the two.
  errors(CachePrecision::BF16, max_rel, mean_rel, max_tok, frob);
  CAPTURE(max_rel, mean_rel, frob);
  CHECK(max_rel <= std::ldexp(1.0, -8));
  CHECK(max_rel > std::ldexp(1.0, -9));  // the bound is nearly attained on 8192 values
  CHECK(mean_rel < 0.002);
  CHECK(mean_rel > 0.001);
  CHECK(frob <= std::ldexp(1.0, -8));

  // INT8 with a per-token scale s_t = max|x_t| / 127: |error| <= s_t / 2, i.e. <= 1/254 = 0.00394
  // of the token's largest magnitude (plus the F32 rounding of s_t, 2^-24 relative).
  errors(CachePrecision::INT8, max_rel, mean_rel, max_tok, frob);
  CAPTURE(max_tok, frob, mean_rel);
  CHECK(max_tok <= (1.0 / 254.0) * (1.0 + 1e-6) + 1e-12);
  CHECK(max_tok > 1.0 / 254.0 * 0.9);  // 128 values per token come close to the bound
  // Rounding errors are ~uniform in [-s/2, s/2]: rms s / sqrt(12); for C = 128 Gaussian values
  // max|x| is about 2.9 sd, so ||E|| / ||X|| ~ (2.9 / 127) / sqrt(12) = 0.0066. Bound: 2x that.
  CHECK(frob < 0.0132);
  CHECK(frob > 0.002);
}

TEST_CASE("prefix cache: INT8 of an all-zero token and decode into a workspace", "[replay]") {
  Mat<float> h = Mat<float>::Zero(3, 4);
  h(1, 2) = -2.54f;  // scale 0.02: q = -127
  std::vector<std::uint8_t> mask = {1, 1, 0};
  Vec<float> s = Vec<float>::Zero(1), c(0);
  Mat<float> a = Mat<float>::Zero(1, 1);
  const PrefixCacheEntry<float> e = lvla::make_prefix_cache_entry<float>(h, mask, s, a, c, 3, CachePrecision::INT8);
  CHECK(e.h_pre.scale[0] == 0.0f);
  CHECK(e.h_pre.scale[1] == Approx(0.02f));
  Mat<float> out(3, 4);
  const float* before = out.data();
  e.decode_h_pre(out);
  CHECK(out.data() == before);  // right-shaped workspace is reused
  CHECK(out(0, 0) == 0.0f);
  CHECK(out(1, 2) == Approx(-2.54f).epsilon(1e-6));
  CHECK(out(2, 3) == 0.0f);
  CHECK(e.shape().context_dim == 0);
}

TEST_CASE("replay: exact payload bytes of entries and buffers", "[replay]") {
  Rng rng(3);
  // h_pre (4, 8), mask (4), state (3), actions (2, 3), context (5); float:
  //   F32:  4*8*4 = 128 + mask 4 + (3 + 6 + 5) * 4 = 56  -> 188
  //   BF16: 4*8*2 =  64 + 4 + 56                          -> 124
  //   INT8: 4*8*1 =  32 + scales 4*4 = 16 + 4 + 56        -> 108
  // double, F64: 4*8*8 = 256 + 4 + 14 * 8 = 112           -> 372
  CHECK(random_entry<float>(rng, 0, CachePrecision::F32).bytes() == 188);
  CHECK(random_entry<float>(rng, 0, CachePrecision::BF16).bytes() == 124);
  CHECK(random_entry<float>(rng, 0, CachePrecision::INT8).bytes() == 108);
  CHECK(random_entry<double>(rng, 0, CachePrecision::F64).bytes() == 372);
  // Raw: 2 cameras of (6, 5, 3) = 180 pixels bytes + 7 ids * 4 = 28 + state 3*4 + actions 6*4 = 36
  //   -> 244 (float); double: 180 + 28 + 9 * 8 = 280
  CHECK(random_raw<float>(rng, 0).bytes() == 244);
  CHECK(random_raw<double>(rng, 0).bytes() == 280);

  // A buffer with 3 entries of task 0, 2 of task 1 and 1 of task 4 (BF16: 124 bytes each).
  ReservoirBuffer<PrefixCacheEntry<float>> buf(10);
  for (std::int64_t t : {0, 0, 1, 0, 4, 1}) buf.offer(random_entry<float>(rng, t, CachePrecision::BF16), rng);
  CHECK(buf.bytes() == 6 * 124);
  const auto by_task = buf.bytes_by_task();
  CHECK(by_task.at(0) == 3 * 124);
  CHECK(by_task.at(1) == 2 * 124);
  CHECK(by_task.at(4) == 124);
  const lvla::ReplayMemoryReport rep = lvla::replay_memory_report(buf);
  CHECK(rep.samples == 6);
  CHECK(rep.tasks == 3);
  CHECK(rep.bytes_per_sample == 124.0);
  CHECK(rep.bytes_per_task == 6 * 124 / 3.0);
  CHECK(rep.count_by_task.at(0) == 3);

  // MiB = 2^20 bytes, two decimals as in the paper's table: 95.70 MiB = 100348723 bytes.
  CHECK(lvla::format_mib(100348723.0) == "95.70 MiB");
  CHECK(lvla::format_mib_per_task(1.5 * 1048576.0) == "1.50 MiB / task");
  CHECK(lvla::format_mib(0.0, 0) == "0 MiB");
  CHECK(rep.mib_per_task(4) == "0.0002 MiB / task");  // 248 / 2^20 = 0.000237
  // Per-task budget: min(c_t, |Omega_t|) entries: min(50, 30) * 188 = 5640 bytes.
  CHECK(lvla::replay_bytes_per_task(188, 50, 30) == 5640.0);
  CHECK(lvla::replay_bytes_per_task(188, 50, 1000) == 9400.0);
}

// ---- files ---------------------------------------------------------------------------------------

TEST_CASE("replay files: prefix caches round-trip in every precision and resume", "[replay][io]") {
  ScratchDir dir;
  for (CachePrecision p : {CachePrecision::F32, CachePrecision::BF16, CachePrecision::INT8, CachePrecision::F64}) {
    INFO("precision " << lvla::cache_precision_name(p));
    Rng rng(11);
    ReservoirBuffer<PrefixCacheEntry<float>> buf(5);
    for (int i = 0; i < 9; ++i) buf.offer(random_entry<float>(rng, i / 3, p), rng);
    const std::string path = dir.file(std::string("cache_") + lvla::cache_precision_name(p) + ".safetensors");
    lvla::save_replay(path, buf, {{"run", "seed-11"}});
    CHECK(dir.count() == 1 + (p == CachePrecision::BF16 ? 1 : p == CachePrecision::INT8 ? 2 : p == CachePrecision::F64 ? 3 : 0));

    const lvla::SafetensorsContents raw = lvla::safetensors_load(path);
    CHECK(raw.metadata.at("lvla.replay.kind") == "prefix_cache");
    CHECK(raw.metadata.at("lvla.replay.precision") == lvla::cache_precision_name(p));
    CHECK(raw.metadata.at("lvla.replay.offered") == "9");
    CHECK(raw.metadata.at("lvla.replay.capacity") == "5");
    CHECK(raw.metadata.at("run") == "seed-11");
    REQUIRE(raw.find("replay.0.h_pre") != nullptr);
    CHECK(raw.find("replay.0.h_pre")->shape == std::vector<std::uint64_t>{4, 8});
    CHECK((raw.find("replay.4.h_pre_scale") != nullptr) == (p == CachePrecision::INT8));
    std::string ids;
    for (std::size_t i = 0; i < buf.size(); ++i) ids += (i ? "," : "") + std::to_string(buf[i].task_id);
    CHECK(raw.metadata.at("lvla.replay.task_ids") == ids);

    ReservoirBuffer<PrefixCacheEntry<float>> back = lvla::load_prefix_cache<float>(path);
    REQUIRE(back.size() == 5);
    CHECK(back.offered() == 9);
    CHECK(back.capacity() == 5);
    for (std::size_t i = 0; i < 5; ++i) require_same(back[i], buf[i]);
    // Loading and continuing gives the same buffer as never stopping.
    Rng cont_a = rng, cont_b = rng;
    for (int i = 9; i < 30; ++i) {
      Rng data_rng(1000 + i);
      Rng data_rng2(1000 + i);
      buf.offer(random_entry<float>(data_rng, 7, p), cont_a);
      back.offer(random_entry<float>(data_rng2, 7, p), cont_b);
    }
    for (std::size_t i = 0; i < 5; ++i) require_same(back[i], buf[i]);
  }
  // A double cache loads into float (values rounded) and an empty buffer round-trips.
  Rng rng(4);
  ReservoirBuffer<PrefixCacheEntry<double>> dbuf(3);
  dbuf.offer(random_entry<double>(rng, 2, CachePrecision::F64), rng);
  lvla::save_replay(dir.file("d.safetensors"), dbuf);
  const auto as_float = lvla::load_prefix_cache<float>(dir.file("d.safetensors"));
  CHECK(as_float[0].state(1) == static_cast<float>(dbuf[0].state(1)));
  CHECK(as_float[0].decode_h_pre()(2, 3) == static_cast<float>(dbuf[0].decode_h_pre()(2, 3)));
  ReservoirBuffer<PrefixCacheEntry<float>> empty(7);
  lvla::save_replay(dir.file("e.safetensors"), empty);
  const auto e = lvla::load_prefix_cache<float>(dir.file("e.safetensors"));
  CHECK(e.size() == 0);
  CHECK(e.capacity() == 7);
  // entries without a gate context (Dc = 0, which make_prefix_cache_entry allows) load back
  ReservoirBuffer<PrefixCacheEntry<float>> no_ctx(2);
  const Mat<float> h = Mat<float>::Ones(3, 4), a = Mat<float>::Ones(2, 3);
  const Vec<float> st = Vec<float>::Ones(3), none(0);
  no_ctx.offer(lvla::make_prefix_cache_entry<float>(h, {1, 1, 0}, st, a, none, 1), rng);
  lvla::save_replay(dir.file("no_ctx.safetensors"), no_ctx);
  const auto nc = lvla::load_prefix_cache<float>(dir.file("no_ctx.safetensors"));
  REQUIRE(nc.size() == 1);
  CHECK(nc[0].context.size() == 0);
  CHECK(nc[0].state == st);
}

TEST_CASE("replay files: raw-sample buffers round-trip", "[replay][io]") {
  ScratchDir dir;
  Rng rng(8);
  ReservoirBuffer<RawSampleEntry<double>> buf(4);
  for (int i = 0; i < 6; ++i) buf.offer(random_raw<double>(rng, i % 2, 3), rng);
  lvla::save_replay(dir.file("raw.safetensors"), buf);
  const auto back = lvla::load_raw_replay<double>(dir.file("raw.safetensors"));
  REQUIRE(back.size() == 4);
  CHECK(back.offered() == 6);
  for (std::size_t i = 0; i < 4; ++i) {
    REQUIRE(back[i].images.size() == 3);
    for (std::size_t k = 0; k < 3; ++k) CHECK(back[i].images[k].pixels == buf[i].images[k].pixels);
    CHECK(back[i].instruction_ids == buf[i].instruction_ids);
    CHECK(back[i].state == buf[i].state);
    CHECK(back[i].actions == buf[i].actions);
    CHECK(back[i].task_id == buf[i].task_id);
  }
  CHECK(back.bytes() == buf.bytes());
  // A raw file is not a prefix cache.
  CHECK_THROWS_WITH(lvla::load_prefix_cache<double>(dir.file("raw.safetensors")),
                    Contains("'raw_sample' replay buffer, expected 'prefix_cache'"));
}

TEST_CASE("replay files: corrupt or inconsistent files name the entry", "[replay][io][bad-input]") {
  ScratchDir dir;
  Rng rng(12);
  ReservoirBuffer<PrefixCacheEntry<float>> buf(4);
  for (int i = 0; i < 4; ++i) buf.offer(random_entry<float>(rng, i, CachePrecision::INT8), rng);
  const lvla::SafetensorsContents good = lvla::replay_to_contents(buf);
  const std::string path = dir.file("bad.safetensors");
  auto write = [&](const lvla::SafetensorsContents& c) { lvla::safetensors_save(path, c.tensors, c.metadata); };
  auto tensor = [](lvla::SafetensorsContents& c, const std::string& name) -> lvla::NamedTensor& {
    for (auto& t : c.tensors)
      if (t.name == name) return t;
    FAIL("no tensor " << name);
    return c.tensors.front();
  };
  auto load = [&] { return lvla::load_prefix_cache<float>(path); };

  write(good);
  CHECK(load().size() == 4);

  {  // an entry of another shape
    lvla::SafetensorsContents c = good;
    const std::vector<float> v = {1, 2, 3, 4};
    tensor(c, "replay.2.state") = lvla::make_tensor("replay.2.state", {4}, v.data());
    write(c);
    CHECK_THROWS_WITH(load(), Contains("entry 2") && Contains("differs from entry 0"));
  }
  {  // a missing tensor
    lvla::SafetensorsContents c = good;
    c.tensors.erase(std::remove_if(c.tensors.begin(), c.tensors.end(),
                                   [](const lvla::NamedTensor& t) { return t.name == "replay.1.prefix_mask"; }),
                    c.tensors.end());
    write(c);
    CHECK_THROWS_WITH(load(), Contains("entry 1") && Contains("'replay.1.prefix_mask' is missing"));
  }
  {  // a tensor of no entry
    lvla::SafetensorsContents c = good;
    c.tensors.push_back(lvla::NamedTensor{"replay.9.h_pre", lvla::Dtype::I8, {1, 1}, {0}});
    write(c);
    CHECK_THROWS_WITH(load(), Contains("'replay.9.h_pre' does not belong"));
  }
  {  // a wrong dtype
    lvla::SafetensorsContents c = good;
    tensor(c, "replay.3.h_pre").dtype = lvla::Dtype::U8;
    write(c);
    CHECK_THROWS_WITH(load(), Contains("entry 3") && Contains("dtype U8, expected I8"));
  }
  {  // mask values other than 0 / 1, a negative INT8 scale, a NaN state
    lvla::SafetensorsContents c = good;
    tensor(c, "replay.0.prefix_mask").bytes[1] = 2;
    write(c);
    CHECK_THROWS_WITH(load(), Contains("entry 0") && Contains("must be 0 or 1"));
    c = good;
    const std::vector<float> s = {-1.0f, 1.0f, 1.0f, 1.0f};
    tensor(c, "replay.1.h_pre_scale") = lvla::make_tensor("replay.1.h_pre_scale", {4}, s.data());
    write(c);
    CHECK_THROWS_WITH(load(), Contains("entry 1") && Contains("finite and >= 0"));
    c = good;
    const std::vector<float> st = {0.0f, std::nanf(""), 0.0f};
    tensor(c, "replay.2.state") = lvla::make_tensor("replay.2.state", {3}, st.data());
    write(c);
    CHECK_THROWS_WITH(load(), Contains("entry 2") && Contains("not finite"));
  }
  {  // inconsistent counts and ids in the metadata
    lvla::SafetensorsContents c = good;
    c.metadata["lvla.replay.offered"] = "3";
    write(c);
    CHECK_THROWS_WITH(load(), Contains("lvla.replay.size is 4"));
    c = good;
    c.metadata["lvla.replay.task_ids"] = "0,1,2";
    write(c);
    CHECK_THROWS_WITH(load(), Contains("lists 3 ids for 4 entries"));
    c = good;
    c.metadata["lvla.replay.capacity"] = "four";
    write(c);
    CHECK_THROWS_WITH(load(), Contains("lvla.replay.capacity must be a non-negative integer"));
    c = good;
    c.metadata.erase("lvla.replay.kind");
    write(c);
    CHECK_THROWS_WITH(load(), Contains("'lvla.replay.kind' is missing"));
  }
  {  // what the entry constructors refuse, the loader refuses too (and sizes it could not hold)
    lvla::SafetensorsContents c = good;
    std::fill(tensor(c, "replay.0.prefix_mask").bytes.begin(), tensor(c, "replay.0.prefix_mask").bytes.end(), 0);
    write(c);
    CHECK_THROWS_WITH(load(), Contains("entry 0") && Contains("marks no token as real"));
    c = good;
    tensor(c, "replay.1.state") = lvla::NamedTensor{"replay.1.state", lvla::Dtype::F32, {0}, {}};
    write(c);
    CHECK_THROWS_WITH(load(), Contains("entry 1") && Contains("must be non-empty"));
    c = good;
    tensor(c, "replay.2.actions") = lvla::NamedTensor{"replay.2.actions", lvla::Dtype::F32, {0, ~std::uint64_t(0)}, {}};
    write(c);
    CHECK_THROWS_WITH(load(), Contains("entry 2") && Contains("two sizes in [1, 2^20]"));
    c = good;
    const std::vector<float> huge = {3e38f, 1.0f, 1.0f, 1.0f};  // finite, but 127 times it is not
    tensor(c, "replay.3.h_pre_scale") = lvla::make_tensor("replay.3.h_pre_scale", {4}, huge.data());
    write(c);
    CHECK_THROWS_WITH(load(), Contains("entry 3") && Contains("127 times it is finite"));
    c = good;
    c.metadata["lvla.replay.task_ids"] = "0,1,2,9223372036854775808";
    write(c);
    CHECK_THROWS_WITH(load(), Contains("above the largest task id"));
    c = good;
    c.metadata["lvla.replay.capacity"] = "1000000000000000000";
    c.metadata["lvla.replay.offered"] = "4";
    write(c);
    CHECK_THROWS_WITH(load(), Contains("lvla.replay.capacity must be in [1, 16777216]"));
  }
  // Saving is atomic: a failed save leaves nothing behind and the old file intact.
  write(good);
  const auto before = fs::file_size(path);
  CHECK_THROWS_AS(lvla::save_replay(dir.file("no_such_dir/x.safetensors"), buf), lvla::Error);
  CHECK_THROWS_WITH(lvla::save_replay(path, buf, {{"lvla.replay.size", "1"}}), Contains("reserved"));
  CHECK(fs::file_size(path) == before);
  CHECK(dir.count() == 1);
}

// ---- invalid input -------------------------------------------------------------------------------

TEST_CASE("replay: invalid input throws lvla::Error", "[replay][bad-input]") {
  Rng rng(1);
  CHECK_THROWS_WITH(ReservoirBuffer<int>(0), Contains("capacity (M) must be > 0"));
  ReservoirBuffer<int> buf(4);
  CHECK_THROWS_WITH(buf.sample(1, rng), Contains("empty"));
  CHECK_THROWS_WITH(buf.add_task(10, 0, rng, [](std::size_t j) { return static_cast<int>(j); }),
                    Contains("quota (c_t) must be > 0"));
  CHECK_THROWS_WITH(lvla::replay_select_indices(0, 5, rng), Contains("pool_size"));
  buf.offer(1, rng);
  buf.offer(2, rng);
  CHECK_THROWS_WITH(buf.sample(3, rng), Contains("k (3) must be <= size() (2)"));
  CHECK_THROWS_WITH(buf.sample(0, rng), Contains("k must be > 0"));
  CHECK_THROWS_WITH(buf[2], Contains("slot 2 out of range"));
  CHECK_THROWS_WITH(buf.restore({4, 10}, {1, 2, 3}), Contains("3 items, but offered = 10"));
  CHECK_THROWS_AS(buf.restore({0, 0}, {}), lvla::Error);
  CHECK(buf.size() == 2);  // unchanged by the failed restores

  // Entries of another shape are refused by the buffer (before any random draw).
  ReservoirBuffer<PrefixCacheEntry<float>> cache(3);
  cache.offer(random_entry<float>(rng, 0, CachePrecision::F32), rng);
  CHECK_THROWS_WITH(cache.offer(random_entry<float>(rng, 0, CachePrecision::F32, 5), rng),
                    Contains("item shape {h_pre (5, 8)"));
  CHECK_THROWS_WITH(cache.offer(random_entry<float>(rng, 0, CachePrecision::BF16), rng), Contains("BF16"));
  CHECK(cache.offered() == 1);
  ReservoirBuffer<RawSampleEntry<float>> raw(3);
  raw.offer(random_raw<float>(rng, 0, 2), rng);
  CHECK_THROWS_WITH(raw.offer(random_raw<float>(rng, 0, 3), rng), Contains("3 x image"));
  CHECK_THROWS_AS(raw.offer(random_raw<float>(rng, 0, 2, 7, 5), rng), lvla::Error);

  // a double too large for a float-based precision would be stored as inf (INT8: inf * 0 = NaN)
  Mat<double> big = Mat<double>::Ones(2, 3);
  big(1, 2) = 1e39;
  for (const CachePrecision p : {CachePrecision::F32, CachePrecision::BF16, CachePrecision::INT8})
    CHECK_THROWS_WITH(lvla::encode_tokens<double>(big, p), Contains("value (1, 2)") && Contains("beyond the range"));
  CHECK(lvla::encode_tokens<double>(big, CachePrecision::F64).rows == 2);

  // make_prefix_cache_entry validates every argument.
  Mat<float> h = Mat<float>::Ones(4, 8), a = Mat<float>::Ones(2, 3);
  Vec<float> s = Vec<float>::Ones(3), c = Vec<float>::Ones(5);
  const std::vector<std::uint8_t> mask = {1, 1, 1, 0};
  CHECK_THROWS_WITH(lvla::make_prefix_cache_entry<float>(h, {1, 1, 1}, s, a, c, 0), Contains("T_pre = 4"));
  CHECK_THROWS_WITH(lvla::make_prefix_cache_entry<float>(h, {0, 0, 0, 0}, s, a, c, 0), Contains("padding"));
  CHECK_THROWS_WITH(lvla::make_prefix_cache_entry<float>(h, {1, 2, 1, 1}, s, a, c, 0), Contains("mask[1]"));
  CHECK_THROWS_WITH(lvla::make_prefix_cache_entry<float>(h, mask, s, a, c, -1), Contains("task_id"));
  CHECK_THROWS_WITH(lvla::make_prefix_cache_entry<float>(Mat<float>(0, 8), {}, s, a, c, 0), Contains("non-empty"));
  CHECK_THROWS_AS(lvla::make_prefix_cache_entry<float>(h, mask, Vec<float>(0), a, c, 0), lvla::Error);
  CHECK_THROWS_AS(lvla::make_prefix_cache_entry<float>(h, mask, s, Mat<float>(0, 3), c, 0), lvla::Error);
  Mat<float> bad = h;
  bad(2, 5) = std::nanf("");
  CHECK_THROWS_WITH(lvla::make_prefix_cache_entry<float>(bad, mask, s, a, c, 0, CachePrecision::INT8),
                    Contains("value (2, 5) is not finite"));
  Vec<float> bad_s = s;
  bad_s(1) = INFINITY;
  CHECK_THROWS_WITH(lvla::make_prefix_cache_entry<float>(h, mask, bad_s, a, c, 0), Contains("state(1)"));
  CHECK_THROWS_WITH(lvla::cache_precision_from_name("FP8"), Contains("unknown cache precision 'FP8'"));

  // make_raw_sample_entry likewise.
  lvla::RgbImage im = lvla::make_rgb_image(4, 4);
  CHECK_THROWS_AS(lvla::make_rgb_image(0, 4), lvla::Error);
  CHECK_THROWS_WITH(lvla::make_raw_sample_entry<float>({}, {}, s, a, 0), Contains("at least one camera"));
  CHECK_THROWS_WITH(lvla::make_raw_sample_entry<float>({im, lvla::make_rgb_image(4, 5)}, {}, s, a, 0),
                    Contains("image 1 is (4, 5)"));
  lvla::RgbImage short_im = im;
  short_im.pixels.pop_back();
  CHECK_THROWS_WITH(lvla::make_raw_sample_entry<float>({short_im}, {}, s, a, 0), Contains("needs 48 bytes, got 47"));
  CHECK_THROWS_WITH(lvla::make_raw_sample_entry<float>({im}, {3, -1}, s, a, 0), Contains("instruction_ids[1]"));

  // Memory helpers.
  CHECK_THROWS_AS(lvla::format_mib(-1.0), lvla::Error);
  CHECK_THROWS_AS(lvla::replay_bytes_per_task(100, 0, 10), lvla::Error);
}
