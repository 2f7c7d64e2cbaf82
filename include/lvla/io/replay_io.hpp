// Replay buffers as safetensors files (io/safetensors.hpp), so a learner can checkpoint its
// cache of eq. 8 and resume the reservoir exactly: entries in slot order plus capacity M and
// offer count n in the metadata (the Rng state is the caller's to save).
//
// Tensors of entry i of a prefix cache: `replay.<i>.h_pre` (T_pre, C) as F32/F64/BF16/I8,
// `replay.<i>.h_pre_scale` (T_pre) F32 for INT8, `replay.<i>.prefix_mask` (T_pre) U8,
// `replay.<i>.state` (Ds), `replay.<i>.actions` (H, A), `replay.<i>.context` (Dc); of a raw buffer:
// `replay.<i>.image.<k>` (H, W, 3) U8, `replay.<i>.instruction` (L) I32, state and actions.
// Metadata `lvla.replay.*`: kind, format version, precision, capacity, offered, size, task ids.
// Loading validates every tensor and throws lvla::Error naming the file and the entry. Writes are
// atomic (temporary file + rename). See docs/replay.md.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "lvla/io/safetensors.hpp"
#include "lvla/replay/prefix_cache.hpp"
#include "lvla/replay/raw_sample.hpp"
#include "lvla/replay/reservoir.hpp"

namespace lvla {

namespace detail {

constexpr const char* kReplayFormatVersion = "1";
/// \brief The largest reservoir capacity M a replay file may declare (entries).
constexpr std::size_t kMaxReplayCapacity = std::size_t(1) << 24;

inline std::string replay_name(std::size_t i, const char* field) {
  return "replay." + std::to_string(i) + "." + field;
}

template <class Int>
NamedTensor int_tensor(const std::string& name, Dtype dtype, std::vector<std::uint64_t> shape,
                       const Int* values, std::size_t n) {
  NamedTensor t;
  t.name = name;
  t.dtype = dtype;
  t.shape = std::move(shape);
  const std::size_t w = dtype_size(dtype);
  t.bytes.resize(n * w);
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint64_t u = static_cast<std::uint64_t>(static_cast<std::int64_t>(values[i]));
    for (std::size_t k = 0; k < w; ++k) t.bytes[i * w + k] = static_cast<std::uint8_t>(u >> (8 * k));
  }
  return t;
}

/// Metadata common to every replay file; `extra` keys must not use the lvla.replay. prefix.
template <class Item>
Metadata replay_metadata(const ReservoirBuffer<Item>& buffer, const char* kind,
                         const Metadata& extra, const std::string& where) {
  Metadata meta;
  for (const auto& kv : extra) {
    LVLA_CHECK(kv.first.rfind("lvla.replay.", 0) != 0, where, ": metadata key '", kv.first,
               "' is reserved (the lvla.replay. prefix belongs to the replay format)");
    meta[kv.first] = kv.second;
  }
  meta["lvla.replay.kind"] = kind;
  meta["lvla.replay.format_version"] = kReplayFormatVersion;
  meta["lvla.replay.capacity"] = std::to_string(buffer.capacity());
  meta["lvla.replay.offered"] = std::to_string(buffer.offered());
  meta["lvla.replay.size"] = std::to_string(buffer.size());
  std::string ids;
  for (std::size_t i = 0; i < buffer.size(); ++i)
    ids += (i ? "," : "") + std::to_string(buffer.items()[i].task_id);
  meta["lvla.replay.task_ids"] = ids;
  return meta;
}

inline const std::string& replay_meta(const Metadata& meta, const std::string& key,
                                      const std::string& where) {
  auto it = meta.find(key);
  LVLA_CHECK(it != meta.end(), where, ": metadata '", key, "' is missing (not a replay file?)");
  return it->second;
}

inline std::uint64_t parse_replay_u64(const std::string& text, const std::string& what,
                                      const std::string& where) {
  LVLA_CHECK(!text.empty() && text.size() <= 19 &&
                 text.find_first_not_of("0123456789") == std::string::npos,
             where, ": ", what, " must be a non-negative integer, got '", text, "'");
  return std::stoull(text);
}

/// The header fields of a replay file, validated: kind, capacity, offered, size, task ids.
struct ReplayHeader {
  ReservoirState state;
  std::size_t size = 0;
  std::vector<std::int64_t> task_ids;  // (size)
};

inline ReplayHeader parse_replay_header(const SafetensorsContents& file, const char* kind,
                                        const std::string& where) {
  const std::string& k = replay_meta(file.metadata, "lvla.replay.kind", where);
  LVLA_CHECK(k == kind, where, ": the file holds a '", k, "' replay buffer, expected '", kind, "'");
  const std::string& v = replay_meta(file.metadata, "lvla.replay.format_version", where);
  LVLA_CHECK(v == kReplayFormatVersion, where, ": replay format version '", v,
             "' is not supported (this library reads version ", kReplayFormatVersion, ")");
  ReplayHeader h;
  h.state.capacity = static_cast<std::size_t>(
      parse_replay_u64(replay_meta(file.metadata, "lvla.replay.capacity", where), "lvla.replay.capacity", where));
  h.state.offered =
      parse_replay_u64(replay_meta(file.metadata, "lvla.replay.offered", where), "lvla.replay.offered", where);
  h.size = static_cast<std::size_t>(
      parse_replay_u64(replay_meta(file.metadata, "lvla.replay.size", where), "lvla.replay.size", where));
  LVLA_CHECK(h.state.capacity > 0 && h.state.capacity <= kMaxReplayCapacity, where, ": lvla.replay.capacity must be in [1, ",
             kMaxReplayCapacity, "], got ", h.state.capacity);
  const std::uint64_t expected = h.state.offered < h.state.capacity
                                     ? h.state.offered
                                     : static_cast<std::uint64_t>(h.state.capacity);
  LVLA_CHECK(h.size == expected, where, ": lvla.replay.size is ", h.size, ", but offered = ",
             h.state.offered, " and capacity = ", h.state.capacity, " imply ", expected);
  const std::string& ids = replay_meta(file.metadata, "lvla.replay.task_ids", where);
  std::size_t pos = 0;
  while (h.size > 0 && pos <= ids.size()) {
    const std::size_t comma = ids.find(',', pos);
    const std::string one = ids.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos);
    const std::uint64_t id =
        parse_replay_u64(one, "entry " + std::to_string(h.task_ids.size()) + " of lvla.replay.task_ids", where);
    LVLA_CHECK(id <= static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max()), where, ": entry ",
               h.task_ids.size(), " of lvla.replay.task_ids is ", id, ", above the largest task id 2^63 - 1");
    h.task_ids.push_back(static_cast<std::int64_t>(id));
    if (comma == std::string::npos) break;
    pos = comma + 1;
  }
  LVLA_CHECK(h.task_ids.size() == h.size, where, ": lvla.replay.task_ids lists ", h.task_ids.size(),
             " ids for ", h.size, " entries");
  return h;
}

/// Looks up a tensor of an entry and checks its dtype and shape.
/// Tensors of a file by name (the loaders look up several per entry).
using ReplayIndex = std::map<std::string, const NamedTensor*>;

inline ReplayIndex replay_index(const SafetensorsContents& file) {
  ReplayIndex index;
  for (const NamedTensor& t : file.tensors) index[t.name] = &t;
  return index;
}

inline const NamedTensor& replay_tensor(const ReplayIndex& file, std::set<std::string>& used,
                                        const std::string& name, const std::vector<Dtype>& dtypes,
                                        const std::string& where) {
  auto it = file.find(name);
  LVLA_CHECK(it != file.end(), where, ": tensor '", name, "' is missing");
  const NamedTensor* t = it->second;
  bool ok = false;
  std::string allowed;
  for (Dtype d : dtypes) {
    ok = ok || t->dtype == d;
    allowed += (allowed.empty() ? "" : " or ") + std::string(dtype_name(d));
  }
  LVLA_CHECK(ok, where, ": tensor '", name, "' has dtype ", dtype_name(t->dtype), ", expected ", allowed);
  used.insert(name);
  return *t;
}

inline void replay_check_rank(const NamedTensor& t, std::size_t rank, const std::string& where) {
  LVLA_CHECK(t.shape.size() == rank, where, ": tensor '", t.name, "' has shape ",
             shape_str(t.shape), ", expected rank ", rank);
}

template <class S>
Vec<S> replay_vector(const NamedTensor& t, const std::string& where) {
  replay_check_rank(t, 1, where);
  const std::vector<S> v = tensor_values<S>(t);
  Vec<S> out(static_cast<Index>(v.size()));
  for (std::size_t i = 0; i < v.size(); ++i) {
    LVLA_CHECK(std::isfinite(static_cast<double>(v[i])), where, ": tensor '", t.name, "' value ", i,
               " is not finite");
    out(static_cast<Index>(i)) = v[i];
  }
  return out;
}

template <class S>
Mat<S> replay_matrix(const NamedTensor& t, const std::string& where) {
  replay_check_rank(t, 2, where);
  LVLA_CHECK(t.shape[0] > 0 && t.shape[1] > 0 && t.shape[0] <= (1u << 20) && t.shape[1] <= (1u << 20), where,
             ": tensor '", t.name, "' has shape ", shape_str(t.shape), ", expected two sizes in [1, 2^20]");
  const std::vector<S> v = tensor_values<S>(t);
  Mat<S> out(static_cast<Index>(t.shape[0]), static_cast<Index>(t.shape[1]));
  for (std::size_t i = 0; i < v.size(); ++i) {
    LVLA_CHECK(std::isfinite(static_cast<double>(v[i])), where, ": tensor '", t.name, "' value ", i,
               " is not finite");
    out.data()[i] = v[i];
  }
  return out;
}

inline void replay_check_no_extra(const SafetensorsContents& file, const std::set<std::string>& used,
                                  const std::string& where) {
  for (const NamedTensor& t : file.tensors)
    LVLA_CHECK(used.count(t.name) == 1, where, ": tensor '", t.name,
               "' does not belong to a replay entry of this buffer");
}

}  // namespace detail

// ---- prefix cache ------------------------------------------------------------------------------

/// \brief The tensors and metadata of a prefix-cache buffer (what save_replay writes).
/// \param extra  additional metadata (keys must not start with "lvla.replay.")
template <class S>
SafetensorsContents replay_to_contents(const ReservoirBuffer<PrefixCacheEntry<S>>& buffer,
                                       const Metadata& extra = {}) {
  const std::string where = "save_replay";
  SafetensorsContents out;
  out.metadata = detail::replay_metadata(buffer, "prefix_cache", extra, where);
  out.metadata["lvla.replay.precision"] =
      buffer.empty() ? "none" : cache_precision_name(buffer.items().front().h_pre.precision);
  for (std::size_t i = 0; i < buffer.size(); ++i) {
    const PrefixCacheEntry<S>& e = buffer.items()[i];
    const std::uint64_t T = static_cast<std::uint64_t>(e.h_pre.rows);
    const std::uint64_t C = static_cast<std::uint64_t>(e.h_pre.cols);
    NamedTensor h;
    h.name = detail::replay_name(i, "h_pre");
    switch (e.h_pre.precision) {
      case CachePrecision::F32: h.dtype = Dtype::F32; break;
      case CachePrecision::F64: h.dtype = Dtype::F64; break;
      case CachePrecision::BF16: h.dtype = Dtype::BF16; break;
      case CachePrecision::INT8: h.dtype = Dtype::I8; break;
    }
    h.shape = {T, C};
    h.bytes = e.h_pre.data;
    out.tensors.push_back(std::move(h));
    if (e.h_pre.precision == CachePrecision::INT8)
      out.tensors.push_back(make_tensor(detail::replay_name(i, "h_pre_scale"), {T},
                                        e.h_pre.scale.data(), Dtype::F32));
    out.tensors.push_back(detail::int_tensor(detail::replay_name(i, "prefix_mask"), Dtype::U8, {T},
                                             e.prefix_mask.data(), e.prefix_mask.size()));
    out.tensors.push_back(make_tensor(detail::replay_name(i, "state"),
                                      {static_cast<std::uint64_t>(e.state.size())}, e.state.data()));
    out.tensors.push_back(make_tensor(detail::replay_name(i, "actions"),
                                      {static_cast<std::uint64_t>(e.actions.rows()),
                                       static_cast<std::uint64_t>(e.actions.cols())},
                                      e.actions.data()));
    out.tensors.push_back(make_tensor(detail::replay_name(i, "context"),
                                      {static_cast<std::uint64_t>(e.context.size())},
                                      e.context.data()));
  }
  return out;
}

/// \brief Rebuilds a prefix-cache buffer from file contents, validating everything: the kind and
/// version, capacity / offered / size consistency, every tensor of every entry (present, dtype,
/// shape, finite values, mask values 0/1, INT8 scales finite and >= 0), one shape and precision
/// for all entries, and no tensor that belongs to no entry. Errors name `source` and the entry.
/// \param source  how errors name the input (a path, or "<memory>")
template <class S>
ReservoirBuffer<PrefixCacheEntry<S>> prefix_cache_from_contents(const SafetensorsContents& file,
                                                                const std::string& source = "<memory>") {
  const std::string where = "load_prefix_cache '" + source + "'";
  const detail::ReplayHeader hdr = detail::parse_replay_header(file, "prefix_cache", where);
  CachePrecision precision = CachePrecision::F32;
  if (hdr.size > 0)
    precision = cache_precision_from_name(detail::replay_meta(file.metadata, "lvla.replay.precision", where));
  const Dtype h_dtype = precision == CachePrecision::F32   ? Dtype::F32
                        : precision == CachePrecision::F64 ? Dtype::F64
                        : precision == CachePrecision::BF16 ? Dtype::BF16
                                                            : Dtype::I8;
  const std::vector<Dtype> real = {Dtype::F32, Dtype::F64};
  const detail::ReplayIndex index = detail::replay_index(file);
  std::set<std::string> used;
  std::vector<PrefixCacheEntry<S>> items;
  items.reserve(hdr.size);
  for (std::size_t i = 0; i < hdr.size; ++i) {
    const std::string ew = where + ": entry " + std::to_string(i);
    PrefixCacheEntry<S> e;
    e.task_id = hdr.task_ids[i];
    const NamedTensor& h = detail::replay_tensor(index, used, detail::replay_name(i, "h_pre"), {h_dtype}, ew);
    detail::replay_check_rank(h, 2, ew);
    LVLA_CHECK(h.shape[0] > 0 && h.shape[1] > 0 && h.shape[0] <= (1u << 20) && h.shape[1] <= (1u << 20), ew,
               ": tensor '", h.name, "' has shape ", detail::shape_str(h.shape), ", expected two sizes in [1, 2^20]");
    e.h_pre.precision = precision;
    e.h_pre.rows = static_cast<Index>(h.shape[0]);
    e.h_pre.cols = static_cast<Index>(h.shape[1]);
    e.h_pre.data = h.bytes;
    if (precision == CachePrecision::INT8) {
      const NamedTensor& sc = detail::replay_tensor(index, used, detail::replay_name(i, "h_pre_scale"),
                                                    {Dtype::F32}, ew);
      LVLA_CHECK(sc.shape == std::vector<std::uint64_t>{h.shape[0]}, ew, ": tensor '", sc.name,
                 "' has shape ", detail::shape_str(sc.shape), ", expected [", h.shape[0], "]");
      e.h_pre.scale = tensor_values<float>(sc);
      for (std::size_t r = 0; r < e.h_pre.scale.size(); ++r)
        LVLA_CHECK(std::isfinite(e.h_pre.scale[r]) && e.h_pre.scale[r] >= 0.0f &&
                       e.h_pre.scale[r] <= std::numeric_limits<float>::max() / 128.0f,
                   ew, ": tensor '", sc.name, "' value ", r,
                   " must be finite and >= 0, and small enough that 127 times it is finite, got ", e.h_pre.scale[r]);
    } else {
      Mat<S> decoded;
      decode_tokens(e.h_pre, decoded);
      for (Index r = 0; r < decoded.size(); ++r)
        LVLA_CHECK(std::isfinite(static_cast<double>(decoded.data()[r])), ew, ": tensor '", h.name,
                   "' value ", r, " is not finite");
    }
    const NamedTensor& m = detail::replay_tensor(index, used, detail::replay_name(i, "prefix_mask"),
                                                 {Dtype::U8}, ew);
    LVLA_CHECK(m.shape == std::vector<std::uint64_t>{h.shape[0]}, ew, ": tensor '", m.name,
               "' has shape ", detail::shape_str(m.shape), ", expected [", h.shape[0], "]");
    e.prefix_mask = m.bytes;
    for (std::size_t r = 0; r < e.prefix_mask.size(); ++r)
      LVLA_CHECK(e.prefix_mask[r] <= 1, ew, ": tensor '", m.name, "' value ", r,
                 " must be 0 or 1, got ", static_cast<int>(e.prefix_mask[r]));
    LVLA_CHECK(std::find(e.prefix_mask.begin(), e.prefix_mask.end(), 1) != e.prefix_mask.end(), ew, ": tensor '",
               m.name, "' marks no token as real (an all-padding prefix attends to nothing)");
    e.state = detail::replay_vector<S>(
        detail::replay_tensor(index, used, detail::replay_name(i, "state"), real, ew), ew);
    e.actions = detail::replay_matrix<S>(
        detail::replay_tensor(index, used, detail::replay_name(i, "actions"), real, ew), ew);
    e.context = detail::replay_vector<S>(
        detail::replay_tensor(index, used, detail::replay_name(i, "context"), real, ew), ew);
    // the context may be empty (Dc = 0, no gate), as make_prefix_cache_entry allows
    LVLA_CHECK(e.state.size() > 0 && e.actions.size() > 0, ew, ": state and actions must be non-empty");
    if (!items.empty())
      LVLA_CHECK(e.shape() == items.front().shape(), ew, ": shape ", e.shape().to_string(),
                 " differs from entry 0's ", items.front().shape().to_string());
    items.push_back(std::move(e));
  }
  detail::replay_check_no_extra(file, used, where);
  ReservoirBuffer<PrefixCacheEntry<S>> buffer(hdr.state.capacity);
  buffer.restore(hdr.state, std::move(items));
  return buffer;
}

/// \brief Saves a prefix-cache or raw-sample buffer to `path` atomically (see the header comment
/// for names); any Item with a replay_to_contents overload.
template <class Item>
void save_replay(const std::string& path, const ReservoirBuffer<Item>& buffer, const Metadata& extra = {}) {
  const SafetensorsContents c = replay_to_contents(buffer, extra);
  safetensors_save(path, c.tensors, c.metadata);
}

/// \brief Loads a prefix-cache buffer saved by save_replay (see prefix_cache_from_contents).
template <class S>
ReservoirBuffer<PrefixCacheEntry<S>> load_prefix_cache(const std::string& path) {
  return prefix_cache_from_contents<S>(safetensors_load(path), path);
}

// ---- raw samples -------------------------------------------------------------------------------

/// \brief The tensors and metadata of a raw-sample buffer (what save_replay writes).
template <class S>
SafetensorsContents replay_to_contents(const ReservoirBuffer<RawSampleEntry<S>>& buffer,
                                       const Metadata& extra = {}) {
  SafetensorsContents out;
  out.metadata = detail::replay_metadata(buffer, "raw_sample", extra, "save_replay");
  out.metadata["lvla.replay.cameras"] =
      std::to_string(buffer.empty() ? 0 : buffer.items().front().images.size());
  for (std::size_t i = 0; i < buffer.size(); ++i) {
    const RawSampleEntry<S>& e = buffer.items()[i];
    for (std::size_t k = 0; k < e.images.size(); ++k) {
      const RgbImage& im = e.images[k];
      NamedTensor t;
      t.name = "replay." + std::to_string(i) + ".image." + std::to_string(k);
      t.dtype = Dtype::U8;
      t.shape = {static_cast<std::uint64_t>(im.height), static_cast<std::uint64_t>(im.width), 3};
      t.bytes = im.pixels;
      out.tensors.push_back(std::move(t));
    }
    out.tensors.push_back(detail::int_tensor(detail::replay_name(i, "instruction"), Dtype::I32,
                                             {static_cast<std::uint64_t>(e.instruction_ids.size())},
                                             e.instruction_ids.data(), e.instruction_ids.size()));
    out.tensors.push_back(make_tensor(detail::replay_name(i, "state"),
                                      {static_cast<std::uint64_t>(e.state.size())}, e.state.data()));
    out.tensors.push_back(make_tensor(detail::replay_name(i, "actions"),
                                      {static_cast<std::uint64_t>(e.actions.rows()),
                                       static_cast<std::uint64_t>(e.actions.cols())},
                                      e.actions.data()));
  }
  return out;
}

/// \brief Rebuilds a raw-sample buffer from file contents with the same checks as
/// prefix_cache_from_contents (images U8 (H, W, 3) of one size, instruction ids I32 >= 0).
template <class S>
ReservoirBuffer<RawSampleEntry<S>> raw_replay_from_contents(const SafetensorsContents& file,
                                                            const std::string& source = "<memory>") {
  const std::string where = "load_raw_replay '" + source + "'";
  const detail::ReplayHeader hdr = detail::parse_replay_header(file, "raw_sample", where);
  const std::size_t cameras = static_cast<std::size_t>(detail::parse_replay_u64(
      detail::replay_meta(file.metadata, "lvla.replay.cameras", where), "lvla.replay.cameras", where));
  LVLA_CHECK(hdr.size == 0 || cameras > 0, where, ": lvla.replay.cameras must be > 0, got 0");
  const std::vector<Dtype> real = {Dtype::F32, Dtype::F64};
  const detail::ReplayIndex index = detail::replay_index(file);
  std::set<std::string> used;
  std::vector<RawSampleEntry<S>> items;
  items.reserve(hdr.size);
  for (std::size_t i = 0; i < hdr.size; ++i) {
    const std::string ew = where + ": entry " + std::to_string(i);
    RawSampleEntry<S> e;
    e.task_id = hdr.task_ids[i];
    for (std::size_t k = 0; k < cameras; ++k) {
      const NamedTensor& t = detail::replay_tensor(
          index, used, "replay." + std::to_string(i) + ".image." + std::to_string(k), {Dtype::U8}, ew);
      LVLA_CHECK(t.shape.size() == 3 && t.shape[2] == 3 && t.shape[0] > 0 && t.shape[1] > 0, ew,
                 ": tensor '", t.name, "' has shape ", detail::shape_str(t.shape),
                 ", expected [H, W, 3] with H, W > 0");
      RgbImage im;
      im.height = static_cast<Index>(t.shape[0]);
      im.width = static_cast<Index>(t.shape[1]);
      im.pixels = t.bytes;
      if (!e.images.empty())
        LVLA_CHECK(im.height == e.images.front().height && im.width == e.images.front().width, ew,
                   ": tensor '", t.name, "' is (", im.height, ", ", im.width, ", 3), image 0 is (",
                   e.images.front().height, ", ", e.images.front().width, ", 3)");
      e.images.push_back(std::move(im));
    }
    const NamedTensor& ins = detail::replay_tensor(index, used, detail::replay_name(i, "instruction"),
                                                   {Dtype::I32}, ew);
    detail::replay_check_rank(ins, 1, ew);
    e.instruction_ids.resize(static_cast<std::size_t>(ins.shape[0]));
    for (std::size_t r = 0; r < e.instruction_ids.size(); ++r) {
      std::uint32_t u = 0;
      for (int b = 0; b < 4; ++b) u |= static_cast<std::uint32_t>(ins.bytes[4 * r + b]) << (8 * b);
      std::int32_t v;
      std::memcpy(&v, &u, 4);
      LVLA_CHECK(v >= 0, ew, ": tensor '", ins.name, "' value ", r, " must be >= 0, got ", v);
      e.instruction_ids[r] = v;
    }
    e.state = detail::replay_vector<S>(
        detail::replay_tensor(index, used, detail::replay_name(i, "state"), real, ew), ew);
    e.actions = detail::replay_matrix<S>(
        detail::replay_tensor(index, used, detail::replay_name(i, "actions"), real, ew), ew);
    LVLA_CHECK(e.state.size() > 0 && e.actions.size() > 0, ew, ": state and actions must be non-empty");
    if (!items.empty())
      LVLA_CHECK(e.shape() == items.front().shape(), ew, ": shape ", e.shape().to_string(),
                 " differs from entry 0's ", items.front().shape().to_string());
    items.push_back(std::move(e));
  }
  detail::replay_check_no_extra(file, used, where);
  ReservoirBuffer<RawSampleEntry<S>> buffer(hdr.state.capacity);
  buffer.restore(hdr.state, std::move(items));
  return buffer;
}

/// \brief Loads a raw-sample buffer saved by save_replay (see raw_replay_from_contents).
template <class S>
ReservoirBuffer<RawSampleEntry<S>> load_raw_replay(const std::string& path) {
  return raw_replay_from_contents<S>(safetensors_load(path), path);
}

}  // namespace lvla
