// The learner's replay memory (paper eqs. 8-10): after each task a random min(c_t, |Omega_t|)
// of its samples enter a reservoir of capacity M (ReservoirBuffer, Vitter's algorithm R), either
// as the cache-efficient entries of LifelongVLA (the detached prefix tokens h_pre, their mask and
// the pooled frozen context, with state and action chunk: PrefixCacheEntry) or as raw samples
// (images and instruction: RawSampleEntry, ER and the raw-replay ablation). Each training step
// draws replay samples with replacement; the learner re-noises them with fresh diffusion
// variables (t', eps'), so a stored tuple is never replayed with its old noise.
#pragma once

#include <algorithm>
#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "lvla/io/replay_io.hpp"
#include "lvla/lifelong/methods.hpp"
#include "lvla/lifelong/task_data.hpp"
#include "lvla/policy/vla_policy.hpp"
#include "lvla/replay/replay.hpp"

namespace lvla {

/// \brief A sample's frozen prefix: tokens h_pre (T_pre, C), their validity and the pooled
/// context (Dc); `images` holds a raw replay sample's decoded pixels.
template <class S>
struct EncodedPrefix {
  Mat<S> h_pre;
  std::vector<unsigned char> valid;
  Vec<S> context;
  std::vector<std::uint8_t> images;
};

template <class S>
class ReplayMemory {
 public:
  /// \param kind      None (no replay), Raw or Prefix
  /// \param capacity  M, the reservoir's capacity
  ReplayMemory(ReplayKind kind, std::size_t capacity) : kind_(kind), prefix_(capacity), raw_(capacity) {}

  ReplayKind kind() const { return kind_; }
  std::size_t size() const {
    if (kind_ == ReplayKind::Prefix) return prefix_.size();
    if (kind_ == ReplayKind::Raw) return raw_.size();
    return 0;
  }
  /// \brief Payload bytes held per task id.
  std::map<std::int64_t, std::size_t> bytes_by_task() const {
    if (kind_ == ReplayKind::Prefix) return prefix_.bytes_by_task();
    if (kind_ == ReplayKind::Raw) return raw_.bytes_by_task();
    return {};
  }
  /// \brief The prefix cache (kind Prefix; empty otherwise).
  const ReservoirBuffer<PrefixCacheEntry<S>>& prefix_cache() const { return prefix_; }

  /// \brief Eq. 8 for a finished task: offers min(quota, |data|) of its samples, chosen with
  /// `rng`. `prefix_of(i)` gives sample i's frozen prefix (kind Prefix: made only for the chosen
  /// samples); `text_of` the tokens of an instruction (kind Raw); `context_of(i)`, if given,
  /// sample i's frozen gate context, kept with a raw entry (RawSampleEntry::context; nullptr:
  /// none).
  void add_task(const TaskData<S>& data, std::size_t quota, CachePrecision precision, Rng& rng,
                const PolicyConfig& pc, const std::function<const EncodedPrefix<S>&(std::size_t)>& prefix_of,
                const std::function<const TextTokens&(const std::string&)>& text_of,
                const std::function<const Vec<S>*(std::size_t)>& context_of = nullptr) {
    if (kind_ == ReplayKind::Prefix) {
      prefix_.add_task(data.samples.size(), quota, rng, [&](std::size_t i) {
        const LifelongSample<S>& s = data.samples[i];
        const EncodedPrefix<S>& d = prefix_of(i);
        return make_prefix_cache_entry<S>(d.h_pre, std::vector<std::uint8_t>(d.valid.begin(), d.valid.end()), s.state,
                                          s.actions, d.context, data.task_id, precision);
      });
    } else if (kind_ == ReplayKind::Raw) {
      raw_.add_task(data.samples.size(), quota, rng, [&](std::size_t i) {
        const LifelongSample<S>& s = data.samples[i];
        std::vector<RgbImage> imgs;
        const std::size_t per = static_cast<std::size_t>(pc.image_size * pc.image_size * 3);
        for (Index k = 0; k < pc.cameras; ++k) {
          RgbImage im = make_rgb_image(pc.image_size, pc.image_size);
          std::copy(s.images.begin() + static_cast<std::ptrdiff_t>(k * per),
                    s.images.begin() + static_cast<std::ptrdiff_t>((k + 1) * per), im.pixels.begin());
          imgs.push_back(std::move(im));
        }
        const TextTokens& t = text_of(s.instruction);
        std::vector<std::int32_t> ids(t.ids.begin(), t.ids.end());
        RawSampleEntry<S> e = make_raw_sample_entry<S>(std::move(imgs), std::move(ids), s.state, s.actions, data.task_id);
        if (context_of)
          if (const Vec<S>* c = context_of(i)) e.context = *c;
        return e;
      });
    }
  }

  /// \brief Sets every raw entry's gate context to `context_of(images, text)` of its decoded
  /// observation (kind Raw; e.g. after load, which brings none).
  void set_raw_contexts(const std::function<Vec<S>(const std::uint8_t*, const TextTokens&)>& context_of) {
    if (kind_ != ReplayKind::Raw || raw_.empty()) return;
    std::vector<RawSampleEntry<S>> items = raw_.items();
    std::vector<std::uint8_t> images;
    TextTokens text;
    for (RawSampleEntry<S>& e : items) {
      decode_raw(e, images, text);
      e.context = context_of(images.data(), text);
    }
    raw_.restore(raw_.state(), std::move(items));
  }

  /// \brief Draws `n` entries with replacement and appends them to `batch` as replay samples
  /// (marked replay; their tensors live here until the next draw).
  void draw(std::size_t n, Rng& rng, std::vector<PolicySample<S>>& batch) {
    const std::vector<std::size_t> slots = kind_ == ReplayKind::Prefix
                                               ? prefix_.sample(n, rng, ReplaySampling::WithReplacement)
                                               : raw_.sample(n, rng, ReplaySampling::WithReplacement);
    decoded_.resize(slots.size());
    for (std::size_t k = 0; k < slots.size(); ++k) batch.push_back(sample(slots[k], decoded_[k]));
  }

  void save(const std::string& path) const {
    if (kind_ == ReplayKind::Prefix) save_replay(path, prefix_);
    if (kind_ == ReplayKind::Raw) save_replay(path, raw_);
  }
  /// \brief Loads a file written by save, after checking every entry against the policy config
  /// `pc` it will be replayed into (image count and size, token count and ids, state, action
  /// chunk, prefix tokens and context widths, finite values): an entry of another shape would be
  /// read past its end. The memory is unchanged when it throws.
  void load(const std::string& path, const PolicyConfig& pc) {
    const std::string where = "ReplayMemory::load('" + path + "')";
    if (kind_ == ReplayKind::Prefix) {
      ReservoirBuffer<PrefixCacheEntry<S>> b = load_prefix_cache<S>(path);
      for (std::size_t i = 0; i < b.size(); ++i) {
        const PrefixCacheEntry<S>& e = b[i];
        LVLA_CHECK(e.h_pre.rows == pc.prefix_tokens() && e.h_pre.cols == pc.width &&
                       static_cast<Index>(e.prefix_mask.size()) == pc.prefix_tokens() && e.context.size() == pc.width &&
                       e.state.size() == pc.state_dim && e.actions.rows() == pc.horizon && e.actions.cols() == pc.action_dim,
                   where, ": entry ", i, " has prefix (", e.h_pre.rows, ", ", e.h_pre.cols, "), context ", e.context.size(),
                   ", state ", e.state.size(), ", actions (", e.actions.rows(), ", ", e.actions.cols(),
                   "); the policy needs prefix (", pc.prefix_tokens(), ", ", pc.width, "), context ", pc.width, ", state ",
                   pc.state_dim, ", actions (", pc.horizon, ", ", pc.action_dim, ")");
        LVLA_CHECK(e.context.allFinite() && e.state.allFinite() && e.actions.allFinite(), where, ": entry ", i,
                   " holds NaN or Inf");
      }
      prefix_ = std::move(b);
    }
    if (kind_ == ReplayKind::Raw) {
      ReservoirBuffer<RawSampleEntry<S>> b = load_raw_replay<S>(path);
      for (std::size_t i = 0; i < b.size(); ++i) {
        const RawSampleEntry<S>& e = b[i];
        const RawSampleShape want{pc.cameras, pc.image_size, pc.image_size, pc.state_dim, pc.horizon, pc.action_dim};
        LVLA_CHECK(e.shape() == want && static_cast<Index>(e.instruction_ids.size()) == pc.max_text_tokens, where,
                   ": entry ", i, " is ", e.shape().to_string(), " with ", e.instruction_ids.size(),
                   " instruction tokens; the policy needs ", want.to_string(), " with ", pc.max_text_tokens);
        for (const RgbImage& im : e.images)
          LVLA_CHECK(im.height == pc.image_size && im.width == pc.image_size &&
                         im.pixels.size() == static_cast<std::size_t>(3 * im.height * im.width),
                     where, ": entry ", i, " has an image of another size");
        for (std::int32_t id : e.instruction_ids)
          LVLA_CHECK(id >= 0 && id < pc.vocab_size, where, ": entry ", i, " has token id ", id, " outside the vocabulary of ",
                     pc.vocab_size);
        LVLA_CHECK(e.state.allFinite() && e.actions.allFinite(), where, ": entry ", i, " holds NaN or Inf");
      }
      raw_ = std::move(b);
    }
  }

 private:
  PolicySample<S> sample(std::size_t slot, EncodedPrefix<S>& d) const {
    PolicySample<S> p;
    p.replay = true;
    if (kind_ == ReplayKind::Prefix) {
      const PrefixCacheEntry<S>& e = prefix_[slot];
      e.decode_h_pre(d.h_pre);
      d.valid.assign(e.prefix_mask.begin(), e.prefix_mask.end());
      d.context = e.context;
      p.h_pre = &d.h_pre;
      p.prefix_valid = &d.valid;
      p.context = &d.context;
      p.state = e.state;
      p.actions = e.actions;
      p.task = e.task_id;
    } else {
      const RawSampleEntry<S>& e = raw_[slot];
      p.task = e.task_id;
      decode_raw(e, d.images, p.text);
      p.images = d.images.data();
      p.state = e.state;
      p.actions = e.actions;
      if (e.context.size() > 0) p.context = &e.context;
    }
    return p;
  }

  // A raw entry's observation as the policy reads it: the cameras' pixels in a row, the tokens.
  static void decode_raw(const RawSampleEntry<S>& e, std::vector<std::uint8_t>& images, TextTokens& text) {
    images.clear();
    for (const RgbImage& im : e.images) images.insert(images.end(), im.pixels.begin(), im.pixels.end());
    text.ids.assign(e.instruction_ids.begin(), e.instruction_ids.end());
    text.valid.resize(text.ids.size());
    for (std::size_t i = 0; i < text.ids.size(); ++i) text.valid[i] = text.ids[i] != WordTokenizer::kPad;
  }

  ReplayKind kind_;
  ReservoirBuffer<PrefixCacheEntry<S>> prefix_;
  ReservoirBuffer<RawSampleEntry<S>> raw_;
  std::vector<EncodedPrefix<S>> decoded_;  // the drawn entries' tensors (scratch)
};

}  // namespace lvla
