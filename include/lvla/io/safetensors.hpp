// Checkpoints as safetensors files: a low-level reader/writer of named tensors (the parameter
// store's files are lvla/io/params_io.hpp).
//
// A file is an 8-byte little-endian header length N, N bytes of JSON (an object mapping each
// tensor name to {dtype, shape, data_offsets}, plus an optional "__metadata__" object of strings,
// padded with spaces to a multiple of 8 bytes), then the raw little-endian tensor data. Loading
// validates every field and byte range before it touches a tensor and throws lvla::Error naming
// the file and the tensor; writes go through a temporary file and an atomic rename. This header
// converts only F32, F64 and BF16 into parameters (other standard dtypes load as raw bytes) and
// does not memory-map: a file is read into memory whole. See docs/checkpoints.md.
#pragma once

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <set>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lvla/core/enum_names.hpp"
#include "lvla/io/atomic_file.hpp"
#include "lvla/core/error.hpp"
#include "lvla/core/param_store.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief Element types of the safetensors format (the names are the format's own).
enum class Dtype { BOOL, U8, I8, F8_E4M3, F8_E5M2, I16, U16, F16, BF16, I32, U32, F32, I64, U64, F64 };

/// \brief Bytes per element of `dtype`.
inline std::size_t dtype_size(Dtype dtype) {
  switch (dtype) {
    case Dtype::BOOL: case Dtype::U8: case Dtype::I8: case Dtype::F8_E4M3: case Dtype::F8_E5M2:
      return 1;
    case Dtype::I16: case Dtype::U16: case Dtype::F16: case Dtype::BF16:
      return 2;
    case Dtype::I32: case Dtype::U32: case Dtype::F32:
      return 4;
    case Dtype::I64: case Dtype::U64: case Dtype::F64:
      return 8;
  }
  throw Error(detail::cat("dtype_size: invalid Dtype value ", static_cast<int>(dtype)));
}

inline constexpr EnumName<Dtype> kDtypeNames[] = {
    {Dtype::BOOL, "BOOL"}, {Dtype::U8, "U8"},     {Dtype::I8, "I8"},     {Dtype::F8_E4M3, "F8_E4M3"},
    {Dtype::F8_E5M2, "F8_E5M2"}, {Dtype::I16, "I16"}, {Dtype::U16, "U16"}, {Dtype::F16, "F16"},
    {Dtype::BF16, "BF16"}, {Dtype::I32, "I32"},   {Dtype::U32, "U32"},   {Dtype::F32, "F32"},
    {Dtype::I64, "I64"},   {Dtype::U64, "U64"},   {Dtype::F64, "F64"}};

/// \brief The format's name of `dtype` ("F32", "BF16", ...).
inline const char* dtype_name(Dtype dtype) { return enum_name(kDtypeNames, dtype, "dtype"); }

/// \brief Parses a dtype name; throws lvla::Error for a name the format does not define.
inline Dtype dtype_from_name(const std::string& name) { return enum_from_name(kDtypeNames, name, "dtype"); }

/// \brief The dtype that stores scalar type S without loss: F32 for float, F64 for double.
template <class S>
constexpr Dtype native_dtype() {
  static_assert(std::is_same<S, float>::value || std::is_same<S, double>::value,
                "lvla: parameters are float or double");
  return std::is_same<S, float>::value ? Dtype::F32 : Dtype::F64;
}

/// \brief One named tensor of a safetensors file: its dtype, shape (any rank; {} is a scalar)
/// and raw little-endian bytes (product(shape) * dtype_size(dtype) of them).
struct NamedTensor {
  std::string name;                  ///< module path, e.g. "decoder.blocks.0.mlp.up.weight"
  Dtype dtype = Dtype::F32;
  std::vector<std::uint64_t> shape;  ///< row-major dimensions
  std::vector<std::uint8_t> bytes;   ///< (numel * dtype_size) little-endian data

  /// Number of elements (1 for a rank-0 tensor).
  std::uint64_t numel() const {
    std::uint64_t n = 1;
    for (std::uint64_t d : shape) n *= d;
    return n;
  }
};

/// \brief An ordered list of named tensors (the in-memory form of a file's tensors).
using TensorDict = std::vector<NamedTensor>;
/// \brief Free-form string metadata, stored under "__metadata__".
using Metadata = std::map<std::string, std::string>;

/// \brief Everything a safetensors file holds: its tensors (in data order) and metadata.
struct SafetensorsContents {
  TensorDict tensors;
  Metadata metadata;

  /// The tensor called `name`, or nullptr.
  const NamedTensor* find(const std::string& name) const {
    for (const NamedTensor& t : tensors)
      if (t.name == name) return &t;
    return nullptr;
  }
};

namespace detail {

/// Largest header the reader accepts (the reference implementation's limit).
constexpr std::uint64_t kSafetensorsMaxHeader = 100000000;

inline std::string shape_str(const std::vector<std::uint64_t>& shape) {
  std::string s = "[";
  for (std::size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
  return s + "]";
}

/// a * b, or false when it overflows 64 bits.
inline bool mul_u64(std::uint64_t a, std::uint64_t b, std::uint64_t& out) {
  if (a != 0 && b > std::numeric_limits<std::uint64_t>::max() / a) return false;
  out = a * b;
  return true;
}

inline void put_u64_le(std::uint8_t* p, std::uint64_t v) {
  for (int i = 0; i < 8; ++i) p[i] = static_cast<std::uint8_t>(v >> (8 * i));
}
inline std::uint64_t get_u64_le(const std::uint8_t* p) {
  std::uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v |= static_cast<std::uint64_t>(p[i]) << (8 * i);
  return v;
}
inline std::uint32_t float_bits(float f) {
  std::uint32_t u;
  std::memcpy(&u, &f, 4);
  return u;
}
inline float bits_float(std::uint32_t u) {
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

/// float -> bfloat16 bits, round to nearest, ties to even; NaN stays a (quiet) NaN.
inline std::uint16_t float_to_bf16(float f) {
  const std::uint32_t u = float_bits(f);
  if (std::isnan(f)) return static_cast<std::uint16_t>((u >> 16) | 0x0040u);
  const std::uint32_t rounding_bias = 0x7FFFu + ((u >> 16) & 1u);
  return static_cast<std::uint16_t>((u + rounding_bias) >> 16);
}

/// double -> bfloat16 bits with one rounding (nearest, ties to even). Rounding through float
/// would round twice; rounding to float with round-to-odd first keeps the result exact because
/// float carries 16 more significand bits than bfloat16.
inline std::uint16_t double_to_bf16(double d) {
  if (std::isnan(d)) return float_to_bf16(static_cast<float>(d));
  float f = static_cast<float>(d);
  if (static_cast<double>(f) != d) {
    if (std::fabs(static_cast<double>(f)) > std::fabs(d)) f = std::nextafter(f, 0.0f);
    f = bits_float(float_bits(f) | 1u);  // round to odd: the sticky bit
  }
  return float_to_bf16(f);
}
inline float bf16_to_float(std::uint16_t b) { return bits_float(static_cast<std::uint32_t>(b) << 16); }

/// Encodes n values of S as `dtype` (F32, F64 or BF16), little-endian, into out.
template <class S>
void encode_values(const S* values, std::size_t n, Dtype dtype, std::uint8_t* out,
                   const std::string& what) {
  switch (dtype) {
    case Dtype::F32:
      for (std::size_t i = 0; i < n; ++i) {
        const std::uint32_t u = float_bits(static_cast<float>(values[i]));
        for (int k = 0; k < 4; ++k) out[4 * i + k] = static_cast<std::uint8_t>(u >> (8 * k));
      }
      return;
    case Dtype::F64:
      for (std::size_t i = 0; i < n; ++i) {
        const double d = static_cast<double>(values[i]);
        std::uint64_t u;
        std::memcpy(&u, &d, 8);
        put_u64_le(out + 8 * i, u);
      }
      return;
    case Dtype::BF16:
      for (std::size_t i = 0; i < n; ++i) {
        const std::uint16_t b = std::is_same<S, double>::value
                                    ? double_to_bf16(static_cast<double>(values[i]))
                                    : float_to_bf16(static_cast<float>(values[i]));
        out[2 * i] = static_cast<std::uint8_t>(b);
        out[2 * i + 1] = static_cast<std::uint8_t>(b >> 8);
      }
      return;
    default:
      throw Error(detail::cat(what, ": dtype ", dtype_name(dtype),
                              " cannot hold parameters (use F32, F64 or BF16)"));
  }
}

/// Decodes n little-endian values of `dtype` (F32, F64 or BF16) into S (F64 -> float rounds
/// to nearest; every other conversion is exact).
template <class S>
void decode_values(const std::uint8_t* in, std::size_t n, Dtype dtype, S* values,
                   const std::string& what) {
  switch (dtype) {
    case Dtype::F32:
      for (std::size_t i = 0; i < n; ++i) {
        std::uint32_t u = 0;
        for (int k = 0; k < 4; ++k) u |= static_cast<std::uint32_t>(in[4 * i + k]) << (8 * k);
        values[i] = static_cast<S>(bits_float(u));
      }
      return;
    case Dtype::F64:
      for (std::size_t i = 0; i < n; ++i) {
        const std::uint64_t u = get_u64_le(in + 8 * i);
        double d;
        std::memcpy(&d, &u, 8);
        values[i] = static_cast<S>(d);
      }
      return;
    case Dtype::BF16:
      for (std::size_t i = 0; i < n; ++i) {
        const std::uint16_t b = static_cast<std::uint16_t>(in[2 * i] | (in[2 * i + 1] << 8));
        values[i] = static_cast<S>(bf16_to_float(b));
      }
      return;
    default:
      throw Error(detail::cat(what, ": dtype ", dtype_name(dtype),
                              " cannot be converted to parameters (F32, F64 or BF16 can)"));
  }
}

/// Writes `bytes` to `path` atomically (lvla::write_file_atomic, errors named "safetensors").
inline void atomic_write_file(const std::string& path, const std::vector<std::uint8_t>& bytes) {
  write_file_atomic(path, bytes.data(), bytes.size(), "safetensors");
}

/// Reads a whole file into memory.
inline std::vector<std::uint8_t> read_file_bytes(const std::string& path) {
  struct stat st;
  LVLA_CHECK(::stat(path.c_str(), &st) == 0, "safetensors: cannot open '", path,
             "' for reading: ", std::strerror(errno));
  LVLA_CHECK(S_ISREG(st.st_mode), "safetensors: '", path, "' is not a regular file");
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  LVLA_CHECK(in.good(), "safetensors: cannot open '", path, "' for reading");
  const std::streamoff size = in.tellg();
  LVLA_CHECK(size >= 0, "safetensors: cannot determine the size of '", path, "'");
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(size));
  in.seekg(0);
  if (size > 0) in.read(reinterpret_cast<char*>(bytes.data()), size);
  LVLA_CHECK(in.good() || (in.eof() && in.gcount() == size), "safetensors: reading '", path,
             "' failed after ", in.gcount(), " of ", size, " bytes");
  return bytes;
}

}  // namespace detail

/// \brief Serializes tensors and metadata into the bytes of a safetensors file.
///
/// Tensors are laid out by descending dtype size, then by name (as the reference implementation
/// does), so every tensor is aligned to its element size; the JSON header has sorted keys and is
/// padded with spaces to a multiple of 8 bytes. Empty metadata writes no "__metadata__" entry.
/// Throws lvla::Error for an empty, duplicate or reserved name, or bytes that do not match the
/// shape.
inline std::vector<std::uint8_t> safetensors_to_bytes(const TensorDict& tensors,
                                                      const Metadata& metadata = {}) {
  std::set<std::string> names;
  std::vector<const NamedTensor*> order;
  for (const NamedTensor& t : tensors) {
    LVLA_CHECK(!t.name.empty(), "safetensors_to_bytes: a tensor has an empty name");
    LVLA_CHECK(t.name != "__metadata__", "safetensors_to_bytes: '__metadata__' is reserved and "
               "cannot name a tensor");
    LVLA_CHECK(names.insert(t.name).second, "safetensors_to_bytes: tensor '", t.name,
               "' appears twice");
    std::uint64_t expected = dtype_size(t.dtype);
    for (std::uint64_t d : t.shape)
      LVLA_CHECK(detail::mul_u64(expected, d, expected), "safetensors_to_bytes: tensor '", t.name,
                 "': shape ", detail::shape_str(t.shape), " overflows 64 bits");
    LVLA_CHECK(expected == t.bytes.size(), "safetensors_to_bytes: tensor '", t.name, "': shape ",
               detail::shape_str(t.shape), " x ", dtype_name(t.dtype), " needs ", expected,
               " bytes, got ", t.bytes.size());
    order.push_back(&t);
  }
  std::stable_sort(order.begin(), order.end(), [](const NamedTensor* a, const NamedTensor* b) {
    const std::size_t sa = dtype_size(a->dtype), sb = dtype_size(b->dtype);
    return sa != sb ? sa > sb : a->name < b->name;
  });

  nlohmann::json header = nlohmann::json::object();
  if (!metadata.empty()) {
    nlohmann::json meta = nlohmann::json::object();
    for (const auto& kv : metadata) meta[kv.first] = kv.second;
    header["__metadata__"] = meta;
  }
  std::uint64_t offset = 0;
  for (const NamedTensor* t : order) {
    const std::uint64_t end = offset + t->bytes.size();
    header[t->name] = {{"dtype", dtype_name(t->dtype)},
                       {"shape", t->shape},
                       {"data_offsets", {offset, end}}};
    offset = end;
  }
  std::string text;
  try {
    text = header.dump();
  } catch (const nlohmann::json::exception& e) {
    throw Error(detail::cat("safetensors_to_bytes: tensor names and metadata must be valid UTF-8 (",
                            e.what(), ")"));
  }
  text.append((8 - text.size() % 8) % 8, ' ');

  std::vector<std::uint8_t> out(8 + text.size() + offset);
  detail::put_u64_le(out.data(), text.size());
  std::memcpy(out.data() + 8, text.data(), text.size());
  std::uint8_t* data = out.data() + 8 + text.size();
  for (const NamedTensor* t : order) {
    if (!t->bytes.empty()) std::memcpy(data, t->bytes.data(), t->bytes.size());
    data += t->bytes.size();
  }
  return out;
}

/// \brief Parses and validates the bytes of a safetensors file.
///
/// Checks, each failure an lvla::Error naming `source` and, where there is one, the tensor:
/// at least 8 bytes; header length N with 2 <= N <= 100 MB and N <= size - 8; the header starts
/// with '{', is well-formed JSON, an object without duplicate keys; "__metadata__", if present,
/// maps strings to strings; every other entry is an object with exactly "dtype" (a known name),
/// "shape" (non-negative integers) and "data_offsets" ([begin, end], begin <= end); shape x dtype
/// size equals end - begin; ranges lie inside the data section, do not overlap and cover it
/// without holes. Tensors come back in data order.
/// \param source  how errors name the input (a path, or "<memory>")
inline SafetensorsContents safetensors_from_bytes(const std::uint8_t* bytes, std::size_t size,
                                                  const std::string& source = "<memory>") {
  using nlohmann::json;
  const std::string where = "safetensors '" + source + "'";
  LVLA_CHECK(bytes != nullptr || size == 0, where, ": null buffer");
  LVLA_CHECK(size >= 8, where, ": truncated: ", size,
             " bytes, but a file starts with an 8-byte header length");
  const std::uint64_t n = detail::get_u64_le(bytes);
  LVLA_CHECK(n >= 2, where, ": header length ", n, " is too small (at least 2 bytes, '{}')");
  LVLA_CHECK(n <= detail::kSafetensorsMaxHeader, where, ": header length ", n,
             " exceeds the limit of ", detail::kSafetensorsMaxHeader, " bytes");
  LVLA_CHECK(n <= size - 8, where, ": header length ", n, " exceeds the ", size - 8,
             " bytes after the length field (file truncated?)");
  const std::uint8_t* hbegin = bytes + 8;
  const std::uint8_t* hend = hbegin + n;
  LVLA_CHECK(hbegin[0] == '{', where, ": header must start with '{', got byte ",
             static_cast<int>(hbegin[0]));

  // nlohmann keeps the last of duplicate keys silently; the callback sees every top-level key.
  std::string duplicate;
  std::set<std::string> keys;
  json header;
  try {
    json::parser_callback_t cb = [&duplicate, &keys](int depth, json::parse_event_t event,
                                                     json& parsed) {
      if (event == json::parse_event_t::key && depth == 1 && duplicate.empty() &&
          !keys.insert(parsed.get<std::string>()).second)
        duplicate = parsed.get<std::string>();
      return true;
    };
    header = json::parse(hbegin, hend, cb);
  } catch (const json::exception& e) {
    throw Error(detail::cat(where, ": header is not well-formed JSON: ", e.what()));
  }
  LVLA_CHECK(header.is_object(), where, ": header must be a JSON object, got ", header.type_name());
  LVLA_CHECK(duplicate.empty(), where, ": tensor '", duplicate, "' appears twice in the header");

  const std::uint64_t data_size = size - 8 - n;
  const std::uint8_t* data = hend;
  SafetensorsContents out;
  struct Range {
    std::uint64_t begin, end;
    std::size_t index;
  };
  std::vector<Range> ranges;
  for (auto it = header.begin(); it != header.end(); ++it) {
    const std::string& name = it.key();
    const json& entry = it.value();
    if (name == "__metadata__") {
      LVLA_CHECK(entry.is_object(), where, ": __metadata__ must be an object of strings, got ",
                 entry.type_name());
      for (auto m = entry.begin(); m != entry.end(); ++m) {
        LVLA_CHECK(m.value().is_string(), where, ": __metadata__ entry '", m.key(),
                   "' must be a string, got ", m.value().type_name());
        out.metadata[m.key()] = m.value().get<std::string>();
      }
      continue;
    }
    const std::string tw = where + ": tensor '" + name + "'";
    LVLA_CHECK(entry.is_object(), tw, ": entry must be an object, got ", entry.type_name());
    for (auto f = entry.begin(); f != entry.end(); ++f)
      LVLA_CHECK(f.key() == "dtype" || f.key() == "shape" || f.key() == "data_offsets", tw,
                 ": unexpected field '", f.key(), "' (fields: dtype, shape, data_offsets)");
    LVLA_CHECK(entry.contains("dtype") && entry["dtype"].is_string(), tw,
               ": needs a string field 'dtype'");
    LVLA_CHECK(entry.contains("shape") && entry["shape"].is_array(), tw,
               ": needs an array field 'shape'");
    LVLA_CHECK(entry.contains("data_offsets") && entry["data_offsets"].is_array(), tw,
               ": needs an array field 'data_offsets'");
    NamedTensor t;
    t.name = name;
    try {
      t.dtype = dtype_from_name(entry["dtype"].get<std::string>());
    } catch (const Error& e) {
      throw Error(detail::cat(tw, ": ", e.what()));
    }
    std::uint64_t nbytes = dtype_size(t.dtype);
    for (const json& d : entry["shape"]) {
      LVLA_CHECK(d.is_number_unsigned(), tw, ": shape entries must be non-negative integers, got ",
                 d.dump());
      t.shape.push_back(d.get<std::uint64_t>());
      LVLA_CHECK(detail::mul_u64(nbytes, t.shape.back(), nbytes), tw, ": shape ",
                 entry["shape"].dump(), " overflows 64 bits");
    }
    const json& offs = entry["data_offsets"];
    LVLA_CHECK(offs.size() == 2 && offs[0].is_number_unsigned() && offs[1].is_number_unsigned(),
               tw, ": data_offsets must be two non-negative integers [begin, end], got ",
               offs.dump());
    const std::uint64_t begin = offs[0].get<std::uint64_t>(), end = offs[1].get<std::uint64_t>();
    LVLA_CHECK(begin <= end, tw, ": data_offsets [", begin, ", ", end, "] has begin > end");
    LVLA_CHECK(end - begin == nbytes, tw, ": shape ", detail::shape_str(t.shape), " x ",
               dtype_name(t.dtype), " is ", nbytes, " bytes, but data_offsets [", begin, ", ",
               end, "] span ", end - begin);
    LVLA_CHECK(end <= data_size, tw, ": data_offsets [", begin, ", ", end,
               "] run past the data section of ", data_size, " bytes");
    ranges.push_back(Range{begin, end, out.tensors.size()});
    out.tensors.push_back(std::move(t));
  }

  std::sort(ranges.begin(), ranges.end(), [](const Range& a, const Range& b) {
    return a.begin != b.begin ? a.begin < b.begin : a.end < b.end;
  });
  std::uint64_t covered = 0;
  const NamedTensor* previous = nullptr;
  for (const Range& r : ranges) {
    const NamedTensor& t = out.tensors[r.index];
    LVLA_CHECK(r.begin >= covered, where, ": tensor '", t.name, "' (bytes [", r.begin, ", ",
               r.end, ")) overlaps tensor '", previous ? previous->name : "", "' (which ends at ",
               covered, ")");
    LVLA_CHECK(r.begin == covered, where, ": tensor '", t.name, "' starts at byte ", r.begin,
               ", leaving a hole of ", r.begin - covered, " bytes after ",
               previous ? "tensor '" + previous->name + "'" : std::string("the header"));
    covered = r.end;
    previous = &t;
  }
  LVLA_CHECK(covered == data_size, where, ": the data section has ", data_size - covered,
             " bytes after the last tensor that no tensor covers");

  TensorDict ordered;
  ordered.reserve(out.tensors.size());
  for (const Range& r : ranges) {
    NamedTensor& t = out.tensors[r.index];
    t.bytes.assign(data + r.begin, data + r.end);
    ordered.push_back(std::move(t));
  }
  out.tensors = std::move(ordered);
  return out;
}

/// \brief safetensors_from_bytes over a byte vector.
inline SafetensorsContents safetensors_from_bytes(const std::vector<std::uint8_t>& bytes,
                                                  const std::string& source = "<memory>") {
  return safetensors_from_bytes(bytes.data(), bytes.size(), source);
}

/// \brief Writes tensors and metadata to `path` atomically (temporary file, fsync, rename).
/// Throws lvla::Error naming the path when the data is invalid or the write fails; an existing
/// file at `path` is then left unchanged.
inline void safetensors_save(const std::string& path, const TensorDict& tensors,
                             const Metadata& metadata = {}) {
  detail::atomic_write_file(path, safetensors_to_bytes(tensors, metadata));
}

/// \brief Reads and validates a safetensors file (see safetensors_from_bytes for the checks).
inline SafetensorsContents safetensors_load(const std::string& path) {
  const std::vector<std::uint8_t> bytes = detail::read_file_bytes(path);
  return safetensors_from_bytes(bytes, path);
}

/// \brief A named tensor of `dtype` (F32, F64 or BF16) built from row-major values.
/// \param values  product(shape) values, row-major
template <class S>
NamedTensor make_tensor(const std::string& name, const std::vector<std::uint64_t>& shape,
                        const S* values, Dtype dtype = native_dtype<S>()) {
  LVLA_CHECK(!name.empty(), "make_tensor: name must not be empty");
  NamedTensor t;
  t.name = name;
  t.dtype = dtype;
  t.shape = shape;
  std::uint64_t nbytes = dtype_size(dtype);
  for (std::uint64_t d : shape)
    LVLA_CHECK(detail::mul_u64(nbytes, d, nbytes), "make_tensor(", name, "): shape ",
               detail::shape_str(shape), " overflows 64 bits");
  LVLA_CHECK(values != nullptr || nbytes == 0, "make_tensor(", name, "): values must not be null");
  t.bytes.resize(static_cast<std::size_t>(nbytes));
  detail::encode_values(values, static_cast<std::size_t>(t.numel()), dtype, t.bytes.data(),
                        "make_tensor(" + name + ")");
  return t;
}

/// \brief The values of an F32, F64 or BF16 tensor converted to S (row-major).
template <class S>
std::vector<S> tensor_values(const NamedTensor& t) {
  const std::uint64_t n = t.numel();
  LVLA_CHECK(t.bytes.size() == n * dtype_size(t.dtype), "tensor_values(", t.name, "): ",
             t.bytes.size(), " bytes do not match shape ", detail::shape_str(t.shape), " x ",
             dtype_name(t.dtype));
  std::vector<S> out(static_cast<std::size_t>(n));
  detail::decode_values(t.bytes.data(), out.size(), t.dtype, out.data(),
                        "tensor_values(" + t.name + ")");
  return out;
}

}  // namespace lvla
