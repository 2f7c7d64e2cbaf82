// Demonstration datasets in the LIBERO / robomimic HDF5 layout: writer, validating reader and a
// recorder that turns env steps into a Demo.
//
// Layout: `data/demo_<i>/actions (N, 7)`, `data/demo_<i>/obs/<key>` (images (N, H, W, 3) uint8,
// low-dimensional arrays (N, D) float64), `rewards (N)`, `dones (N)`, `states (N, S)`; attributes
// `data.problem_info` (JSON with `language_instruction`), `data.env_args` (JSON), `data.num_demos`
// and `demo_<i>.num_samples`. The reader accepts files written by LIBERO as well: it checks keys,
// ranks, shapes and element types and throws lvla::Error naming the file and the offending key.
// Writes build the file in memory and go through write_file_atomic, so a crash never leaves a
// half-written file.
//
// Files from strangers are untrusted input: every attribute and dataset is checked for class,
// rank, element count and byte size (DemoReadLimits) before anything is allocated or read, and
// non-finite numbers are refused. What this cannot cover is libhdf5 itself: Debian's 1.10.8
// over-reads and can crash inside H5Dread / H5Aexists on some corrupted files (see
// docs/reliability.md); read demonstrations you did not make in a process you can afford to lose.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <map>
#include <string>
#include <vector>

#include <hdf5.h>
#include <nlohmann/json.hpp>

#include "lvla/core/error.hpp"
#include "lvla/core/tensor.hpp"
#include "lvla/io/atomic_file.hpp"
#include "lvla/sim/env.hpp"

namespace lvla {
namespace sim {

/// \brief A sequence of images, (n, height, width, channels) uint8, row-major.
struct ImageSequence {
  int n = 0, height = 0, width = 0, channels = 3;
  std::vector<std::uint8_t> data;  ///< (n, height, width, channels)
};

/// \brief One demonstration episode.
struct Demo {
  Mat<double> actions;                           ///< (N, 7)
  std::map<std::string, Mat<double>> lowdim;     ///< key -> (N, D), e.g. joint_states (N, 7)
  std::map<std::string, ImageSequence> images;   ///< key -> (N, H, W, 3), e.g. agentview_rgb
  std::vector<double> rewards;                   ///< (N), 1 where the goal holds
  std::vector<double> dones;                     ///< (N), 1 at the last step
  Mat<double> states;                            ///< (N, S) flattened simulator states, may be empty
  /// Number of steps N.
  int num_samples() const { return static_cast<int>(actions.rows()); }
};

/// \brief A file of demonstrations of one task.
struct DemoDataset {
  std::string instruction;                ///< problem_info.language_instruction
  std::string problem_info = "{}";        ///< the full problem_info JSON
  std::string env_args = "{}";            ///< env_args JSON
  std::vector<Demo> demos;
};

/// \brief Bounds on what read_demo_dataset allocates from sizes a file declares.
struct DemoReadLimits {
  std::uint64_t max_array_bytes = std::uint64_t(1) << 31;  ///< one dataset, after conversion (2 GiB)
  std::uint64_t max_attribute_bytes = std::uint64_t(1) << 20;  ///< one string attribute (1 MiB)
  std::uint64_t max_image_side = 4096;  ///< image height and width
  std::uint64_t max_columns = 4096;     ///< columns of a low-dimensional array
  std::uint64_t max_chunk_bytes = std::uint64_t(1) << 28;  ///< one storage chunk, which libhdf5 reads whole (256 MiB)
  std::uint64_t max_group_members = 100000;  ///< demos in data/, keys in obs/
};

namespace detail {

/// Closes an HDF5 handle on scope exit.
class H5Handle {
 public:
  H5Handle(hid_t id, herr_t (*close)(hid_t)) : id_(id), close_(close) {}
  ~H5Handle() {
    if (id_ >= 0) close_(id_);
  }
  H5Handle(const H5Handle&) = delete;
  H5Handle& operator=(const H5Handle&) = delete;
  hid_t get() const { return id_; }
  bool ok() const { return id_ >= 0; }

 private:
  hid_t id_;
  herr_t (*close_)(hid_t);
};

/// Silences HDF5's own error printing while our calls run (we report errors ourselves).
class H5Quiet {
 public:
  H5Quiet() {
    H5Eget_auto2(H5E_DEFAULT, &func_, &data_);
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  }
  ~H5Quiet() { H5Eset_auto2(H5E_DEFAULT, func_, data_); }

 private:
  H5E_auto2_t func_ = nullptr;
  void* data_ = nullptr;
};

inline void h5_write(hid_t loc, const std::string& name, hid_t mem_type, const std::vector<hsize_t>& dims,
                     const void* buf, const std::string& path) {
  H5Handle space(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr), H5Sclose);
  H5Handle dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  // chunk + compress images (they dominate the file size)
  if (dims.size() == 4 && dims[0] > 0) {
    std::vector<hsize_t> chunk = dims;
    chunk[0] = 1;
    H5Pset_chunk(dcpl.get(), 4, chunk.data());
    H5Pset_deflate(dcpl.get(), 4);
  }
  H5Handle ds(H5Dcreate2(loc, name.c_str(), mem_type, space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT), H5Dclose);
  LVLA_CHECK(ds.ok(), "write_demo_dataset: cannot create dataset '", name, "' in ", path);
  LVLA_CHECK(H5Dwrite(ds.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, buf) >= 0,
             "write_demo_dataset: cannot write dataset '", name, "' in ", path);
}

inline void h5_attr_string(hid_t loc, const char* name, const std::string& value) {
  H5Handle type(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(type.get(), std::max<std::size_t>(1, value.size()));
  H5Tset_strpad(type.get(), H5T_STR_NULLPAD);
  H5Handle space(H5Screate(H5S_SCALAR), H5Sclose);
  H5Handle attr(H5Acreate2(loc, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  const std::string v = value.empty() ? std::string(1, '\0') : value;
  H5Awrite(attr.get(), type.get(), v.data());
}

inline void h5_attr_int(hid_t loc, const char* name, long long value) {
  H5Handle space(H5Screate(H5S_SCALAR), H5Sclose);
  H5Handle attr(H5Acreate2(loc, name, H5T_NATIVE_LLONG, space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  H5Awrite(attr.get(), H5T_NATIVE_LLONG, &value);
}

/// Reads a scalar string attribute (fixed or variable length); returns false when absent.
/// Throws when it is not one string (an array of strings would not fit the buffer) or is
/// larger than `max_bytes`.
inline bool h5_read_attr_string(hid_t loc, const char* name, std::string& out, const std::string& where,
                                std::uint64_t max_bytes) {
  if (H5Aexists(loc, name) <= 0) return false;
  H5Handle attr(H5Aopen(loc, name, H5P_DEFAULT), H5Aclose);
  LVLA_CHECK(attr.ok(), where, ": cannot open attribute '", name, "'");
  H5Handle type(H5Aget_type(attr.get()), H5Tclose);
  LVLA_CHECK(type.ok() && H5Tget_class(type.get()) == H5T_STRING, where, ": attribute '", name, "' must be a string");
  H5Handle space(H5Aget_space(attr.get()), H5Sclose);
  LVLA_CHECK(space.ok() && H5Sget_simple_extent_npoints(space.get()) == 1, where, ": attribute '", name,
             "' must be one string, not an array of ", space.ok() ? H5Sget_simple_extent_npoints(space.get()) : -1);
  if (H5Tis_variable_str(type.get()) > 0) {
    H5Handle mem(H5Tcopy(H5T_C_S1), H5Tclose);
    H5Tset_size(mem.get(), H5T_VARIABLE);
    H5Tset_cset(mem.get(), H5Tget_cset(type.get()));
    char* s = nullptr;
    if (H5Aread(attr.get(), mem.get(), &s) < 0) return false;
    out = s ? std::string(s, ::strnlen(s, max_bytes + 1)) : "";
    H5free_memory(s);
    LVLA_CHECK(out.size() <= max_bytes, where, ": attribute '", name, "' is longer than ", max_bytes, " bytes");
  } else {
    const std::size_t n = H5Tget_size(type.get());
    LVLA_CHECK(n > 0 && n <= max_bytes, where, ": attribute '", name, "' declares ", n, " bytes (limit ", max_bytes,
               ")");
    std::string buf(n, '\0');
    if (H5Aread(attr.get(), type.get(), &buf[0]) < 0) return false;
    out = buf.substr(0, buf.find('\0'));
  }
  return true;
}

/// Shape of a dataset (rank 0 to 8); throws when it has no simple dataspace.
inline std::vector<hsize_t> h5_shape(hid_t ds, const std::string& where) {
  H5Handle space(H5Dget_space(ds), H5Sclose);
  LVLA_CHECK(space.ok(), where, ": a dataset has no dataspace");
  const int rank = H5Sget_simple_extent_ndims(space.get());
  LVLA_CHECK(rank >= 0 && rank <= 8, where, ": a dataset has rank ", rank, " (expected 1 to 4)");
  std::vector<hsize_t> dims(static_cast<std::size_t>(rank));
  if (rank > 0) LVLA_CHECK(H5Sget_simple_extent_dims(space.get(), dims.data(), nullptr) == rank, where,
                           ": cannot read a dataset's shape");
  return dims;
}

/// Checks what libhdf5 itself would allocate to read a dataset: the element size the file
/// declares (numbers are at most 16 bytes) and, for a chunked layout, the bytes of one chunk
/// (libhdf5 allocates a whole chunk per read, whatever the dataspace says).
inline void h5_check_storage(hid_t ds, hid_t type, const std::string& where, const std::string& key,
                             std::uint64_t max_bytes) {
  const std::size_t elem = H5Tget_size(type);
  LVLA_CHECK(elem >= 1 && elem <= 16, where, ": dataset '", key, "' declares ", elem, "-byte elements (numbers have 1 to 16)");
  H5Handle dcpl(H5Dget_create_plist(ds), H5Pclose);
  LVLA_CHECK(dcpl.ok(), where, ": dataset '", key, "' has no creation properties");
  if (H5Pget_layout(dcpl.get()) != H5D_CHUNKED) return;
  hsize_t chunk[32];
  const int rank = H5Pget_chunk(dcpl.get(), 32, chunk);
  LVLA_CHECK(rank >= 1 && rank <= 32, where, ": dataset '", key, "' has a chunk of rank ", rank);
  std::uint64_t bytes = elem;
  for (int i = 0; i < rank; ++i) {
    LVLA_CHECK(chunk[i] >= 1 && bytes <= max_bytes / chunk[i], where, ": dataset '", key,
               "' declares chunks of more than ", max_bytes, " bytes");
    bytes *= chunk[i];
  }
}

/// Elements of `dims` times `elem_bytes`, checked against `max_bytes` without overflow.
inline std::size_t h5_checked_bytes(const std::vector<hsize_t>& dims, std::uint64_t elem_bytes,
                                    std::uint64_t max_bytes, const std::string& where, const std::string& key) {
  std::uint64_t total = elem_bytes;
  for (hsize_t d : dims) {
    LVLA_CHECK(d == 0 || total <= max_bytes / d, where, ": dataset '", key, "' declares more than ", max_bytes,
               " bytes (DemoReadLimits::max_array_bytes)");
    total *= d;
  }
  LVLA_CHECK(total <= max_bytes, where, ": dataset '", key, "' declares ", total, " bytes, more than ", max_bytes,
             " (DemoReadLimits::max_array_bytes)");
  return static_cast<std::size_t>(total);
}

inline std::string shape_str(const std::vector<hsize_t>& d) {
  std::string s = "(";
  for (std::size_t i = 0; i < d.size(); ++i) s += (i ? ", " : "") + std::to_string(d[i]);
  return s + ")";
}

/// Reads a numeric dataset of rank 1 or 2 with `rows` rows as (rows, D) finite doubles.
inline Mat<double> h5_read_matrix(hid_t group, const std::string& key, long rows, const std::string& where,
                                  const DemoReadLimits& limits) {
  H5Handle ds(H5Dopen2(group, key.c_str(), H5P_DEFAULT), H5Dclose);
  LVLA_CHECK(ds.ok(), where, ": missing dataset '", key, "'");
  H5Handle type(H5Dget_type(ds.get()), H5Tclose);
  const H5T_class_t cls = H5Tget_class(type.get());
  LVLA_CHECK(cls == H5T_FLOAT || cls == H5T_INTEGER, where, ": dataset '", key,
             "' must hold numbers (float or integer), got HDF5 type class ", static_cast<int>(cls));
  const std::vector<hsize_t> dims = h5_shape(ds.get(), where);
  LVLA_CHECK(dims.size() == 1 || dims.size() == 2, where, ": dataset '", key, "' must be 1-D or 2-D, got shape ",
             shape_str(dims));
  if (rows >= 0)
    LVLA_CHECK(dims[0] == static_cast<hsize_t>(rows), where, ": dataset '", key, "' has ", dims[0],
               " rows, expected ", rows, " (one per step)");
  if (dims.size() == 2)
    LVLA_CHECK(dims[1] <= limits.max_columns, where, ": dataset '", key, "' has ", dims[1], " columns (limit ",
               limits.max_columns, ")");
  h5_checked_bytes(dims, sizeof(double), limits.max_array_bytes, where, key);
  h5_check_storage(ds.get(), type.get(), where, key, limits.max_chunk_bytes);
  const long cols = dims.size() == 2 ? static_cast<long>(dims[1]) : 1;
  Mat<double> m(static_cast<long>(dims[0]), cols);
  if (m.size() > 0)
    LVLA_CHECK(H5Dread(ds.get(), H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, m.data()) >= 0, where,
               ": cannot read dataset '", key, "'");
  LVLA_CHECK(m.allFinite(), where, ": dataset '", key, "' contains NaN or Inf");
  return m;
}

inline bool h5_exists(hid_t loc, const std::string& name) { return H5Lexists(loc, name.c_str(), H5P_DEFAULT) > 0; }

/// Names of the links of a group (at most `max_links`; a corrupted group can declare billions).
inline std::vector<std::string> h5_children(hid_t group, const std::string& where, std::uint64_t max_links) {
  std::vector<std::string> names;
  H5G_info_t info;
  if (H5Gget_info(group, &info) < 0) return names;
  LVLA_CHECK(info.nlinks <= max_links, where, ": a group declares ", info.nlinks, " members (limit ", max_links,
             ", DemoReadLimits::max_group_members)");
  for (hsize_t i = 0; i < info.nlinks; ++i) {
    const ssize_t n = H5Lget_name_by_idx(group, ".", H5_INDEX_NAME, H5_ITER_INC, i, nullptr, 0, H5P_DEFAULT);
    if (n < 0) continue;
    LVLA_CHECK(n <= 4096, where, ": a member name of ", n, " bytes");
    std::string s(static_cast<std::size_t>(n) + 1, '\0');
    H5Lget_name_by_idx(group, ".", H5_INDEX_NAME, H5_ITER_INC, i, &s[0], s.size(), H5P_DEFAULT);
    s.resize(static_cast<std::size_t>(n));
    names.push_back(s);
  }
  return names;
}

}  // namespace detail

/// \brief Writes `dataset` to `path` in the LIBERO / robomimic layout (atomically).
/// \throws lvla::Error when a demo's arrays disagree on their number of steps or the file cannot
/// be written.
inline void write_demo_dataset(const std::string& path, const DemoDataset& dataset) {
  using detail::H5Handle;
  LVLA_CHECK(!path.empty(), "write_demo_dataset: path is empty");
  for (std::size_t i = 0; i < dataset.demos.size(); ++i) {
    const Demo& d = dataset.demos[i];
    const long n = d.actions.rows();
    LVLA_CHECK(d.actions.cols() == 7, "write_demo_dataset: demo ", i, " actions must be (N, 7), got (", n, ", ",
               d.actions.cols(), ")");
    for (const auto& kv : d.lowdim)
      LVLA_CHECK(kv.second.rows() == n, "write_demo_dataset: demo ", i, " obs '", kv.first, "' has ",
                 kv.second.rows(), " rows, expected ", n);
    for (const auto& kv : d.images) {
      const ImageSequence& im = kv.second;
      LVLA_CHECK(im.n == n && im.data.size() == static_cast<std::size_t>(im.n) * im.height * im.width * im.channels,
                 "write_demo_dataset: demo ", i, " images '", kv.first, "' must hold ", n, " frames of ",
                 im.height, "x", im.width, "x", im.channels);
    }
    LVLA_CHECK(d.rewards.empty() || static_cast<long>(d.rewards.size()) == n, "write_demo_dataset: demo ", i,
               " rewards must have ", n, " entries");
    LVLA_CHECK(d.dones.empty() || static_cast<long>(d.dones.size()) == n, "write_demo_dataset: demo ", i,
               " dones must have ", n, " entries");
    LVLA_CHECK(d.states.size() == 0 || d.states.rows() == n, "write_demo_dataset: demo ", i, " states must have ",
               n, " rows");
  }
  detail::H5Quiet quiet;
  std::vector<char> image;  // the whole file, built in memory (HDF5's core driver, no backing store)
  {
    H5Handle fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
    LVLA_CHECK(fapl.ok() && H5Pset_fapl_core(fapl.get(), 1 << 20, 0) >= 0,
               "write_demo_dataset: cannot set up an in-memory HDF5 file for '", path, "'");
    H5Handle file(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl.get()), H5Fclose);
    LVLA_CHECK(file.ok(), "write_demo_dataset: cannot create an in-memory HDF5 file for '", path, "'");
    H5Handle data(H5Gcreate2(file.get(), "data", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose);
    nlohmann::json info = nlohmann::json::parse(dataset.problem_info.empty() ? "{}" : dataset.problem_info, nullptr, false);
    if (info.is_discarded() || !info.is_object()) info = nlohmann::json::object();
    info["language_instruction"] = dataset.instruction;
    detail::h5_attr_string(data.get(), "problem_info", info.dump());
    detail::h5_attr_string(data.get(), "env_args", dataset.env_args);
    detail::h5_attr_int(data.get(), "num_demos", static_cast<long long>(dataset.demos.size()));
    long long total = 0;
    for (std::size_t i = 0; i < dataset.demos.size(); ++i) {
      const Demo& d = dataset.demos[i];
      const hsize_t n = static_cast<hsize_t>(d.actions.rows());
      total += static_cast<long long>(n);
      H5Handle g(H5Gcreate2(data.get(), ("demo_" + std::to_string(i)).c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
                 H5Gclose);
      detail::h5_attr_int(g.get(), "num_samples", static_cast<long long>(n));
      detail::h5_write(g.get(), "actions", H5T_NATIVE_DOUBLE, {n, 7}, d.actions.data(), path);
      std::vector<double> rewards = d.rewards, dones = d.dones;
      rewards.resize(n, 0.0);
      dones.resize(n, 0.0);
      std::vector<std::uint8_t> dones_u8(n);
      for (hsize_t k = 0; k < n; ++k) dones_u8[k] = dones[k] > 0.5 ? 1 : 0;
      detail::h5_write(g.get(), "rewards", H5T_NATIVE_DOUBLE, {n}, rewards.data(), path);
      detail::h5_write(g.get(), "dones", H5T_NATIVE_UINT8, {n}, dones_u8.data(), path);
      if (d.states.size() > 0)
        detail::h5_write(g.get(), "states", H5T_NATIVE_DOUBLE, {n, static_cast<hsize_t>(d.states.cols())},
                         d.states.data(), path);
      H5Handle obs(H5Gcreate2(g.get(), "obs", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose);
      for (const auto& kv : d.lowdim)
        detail::h5_write(obs.get(), kv.first, H5T_NATIVE_DOUBLE, {n, static_cast<hsize_t>(kv.second.cols())},
                         kv.second.data(), path);
      for (const auto& kv : d.images) {
        const ImageSequence& im = kv.second;
        detail::h5_write(obs.get(), kv.first, H5T_NATIVE_UINT8,
                         {n, static_cast<hsize_t>(im.height), static_cast<hsize_t>(im.width),
                          static_cast<hsize_t>(im.channels)},
                         im.data.data(), path);
      }
    }
    detail::h5_attr_int(data.get(), "total", total);
    LVLA_CHECK(H5Fflush(file.get(), H5F_SCOPE_GLOBAL) >= 0, "write_demo_dataset: cannot flush '", path, "'");
    const ssize_t size = H5Fget_file_image(file.get(), nullptr, 0);
    LVLA_CHECK(size > 0, "write_demo_dataset: cannot size the file image of '", path, "'");
    image.resize(static_cast<std::size_t>(size));
    LVLA_CHECK(H5Fget_file_image(file.get(), image.data(), image.size()) == size,
               "write_demo_dataset: cannot copy the file image of '", path, "'");
  }
  write_file_atomic(path, image.data(), image.size(), "write_demo_dataset");
}

/// \brief Reads a LIBERO / robomimic demonstration file, validating its structure.
///
/// Accepts any float or integer element type for actions and low-dimensional observations
/// (converted to double) and uint8 images of rank 4 with 1, 3 or 4 channels.
/// \throws lvla::Error naming the file and key when the file is missing, is not HDF5, lacks
/// `data` or a demo's `actions`, has arrays of the wrong rank, shape or type, arrays larger than
/// `limits` allow, or non-finite numbers.
inline DemoDataset read_demo_dataset(const std::string& path, const DemoReadLimits& limits = {}) {
  using detail::H5Handle;
  detail::H5Quiet quiet;
  FILE* probe = std::fopen(path.c_str(), "rb");
  LVLA_CHECK(probe != nullptr, "read_demo_dataset: cannot open '", path, "' (no such file or not readable)");
  std::fclose(probe);
  LVLA_CHECK(H5Fis_hdf5(path.c_str()) > 0, "read_demo_dataset: '", path, "' is not an HDF5 file");
  H5Handle file(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  LVLA_CHECK(file.ok(), "read_demo_dataset: cannot open HDF5 file '", path, "'");
  LVLA_CHECK(detail::h5_exists(file.get(), "data"), "read_demo_dataset: '", path,
             "' has no group 'data' (expected the LIBERO / robomimic layout data/demo_<i>/...)");
  H5Handle data(H5Gopen2(file.get(), "data", H5P_DEFAULT), H5Gclose);
  LVLA_CHECK(data.ok(), "read_demo_dataset: '", path, "': 'data' is not a group");
  DemoDataset out;
  std::string s;
  const std::string where_data = "read_demo_dataset: '" + path + "' data";
  if (detail::h5_read_attr_string(data.get(), "problem_info", s, where_data, limits.max_attribute_bytes)) {
    out.problem_info = s;
    const nlohmann::json info = nlohmann::json::parse(s, nullptr, false);
    LVLA_CHECK(!info.is_discarded() && info.is_object(), "read_demo_dataset: '", path,
               "': attribute data.problem_info is not a JSON object");
    if (info.contains("language_instruction") && info["language_instruction"].is_string())
      out.instruction = info["language_instruction"].get<std::string>();
  }
  if (detail::h5_read_attr_string(data.get(), "env_args", s, where_data, limits.max_attribute_bytes)) out.env_args = s;

  // demo_<i>, in numeric order
  std::vector<std::pair<long, std::string>> demos;
  for (const std::string& name : detail::h5_children(data.get(), where_data, limits.max_group_members)) {
    if (name.rfind("demo_", 0) != 0) continue;
    const std::string num = name.substr(5);
    LVLA_CHECK(!num.empty() && num.size() <= 9 && std::all_of(num.begin(), num.end(), ::isdigit),
               "read_demo_dataset: '", path, "': unexpected group name 'data/", name,
               "' (expected demo_<integer> below 10^9)");
    demos.emplace_back(std::stol(num), name);
  }
  std::sort(demos.begin(), demos.end());
  LVLA_CHECK(!demos.empty(), "read_demo_dataset: '", path, "' has no data/demo_<i> groups");
  for (const auto& entry : demos) {
    const std::string where = "read_demo_dataset: '" + path + "' data/" + entry.second;
    H5Handle g(H5Gopen2(data.get(), entry.second.c_str(), H5P_DEFAULT), H5Gclose);
    LVLA_CHECK(g.ok(), where, " is not a group");
    Demo demo;
    demo.actions = detail::h5_read_matrix(g.get(), "actions", -1, where, limits);
    const long n = demo.actions.rows();
    LVLA_CHECK(demo.actions.cols() == 7, where, ": actions must be (N, 7), got (", n, ", ", demo.actions.cols(), ")");
    LVLA_CHECK(demo.actions.allFinite(), where, ": actions contain NaN or Inf");
    if (detail::h5_exists(g.get(), "rewards")) {
      const Mat<double> r = detail::h5_read_matrix(g.get(), "rewards", n, where, limits);
      demo.rewards.assign(r.data(), r.data() + r.size());
    }
    if (detail::h5_exists(g.get(), "dones")) {
      const Mat<double> r = detail::h5_read_matrix(g.get(), "dones", n, where, limits);
      demo.dones.assign(r.data(), r.data() + r.size());
    }
    if (detail::h5_exists(g.get(), "states")) demo.states = detail::h5_read_matrix(g.get(), "states", n, where, limits);
    LVLA_CHECK(detail::h5_exists(g.get(), "obs"), where, ": missing group 'obs'");
    H5Handle obs(H5Gopen2(g.get(), "obs", H5P_DEFAULT), H5Gclose);
    LVLA_CHECK(obs.ok(), where, ": 'obs' is not a group");
    for (const std::string& key : detail::h5_children(obs.get(), where + "/obs", limits.max_group_members)) {
      H5Handle ds(H5Dopen2(obs.get(), key.c_str(), H5P_DEFAULT), H5Dclose);
      LVLA_CHECK(ds.ok(), where, ": obs/", key, " is not a dataset");
      const std::vector<hsize_t> dims = detail::h5_shape(ds.get(), where);
      H5Handle type(H5Dget_type(ds.get()), H5Tclose);
      LVLA_CHECK(type.ok(), where, ": obs/", key, " has no element type");
      if (dims.size() == 4) {
        LVLA_CHECK(H5Tget_class(type.get()) == H5T_INTEGER && H5Tget_size(type.get()) == 1, where, ": obs/", key,
                   " is an image array and must be uint8");
        LVLA_CHECK(static_cast<long>(dims[0]) == n, where, ": obs/", key, " has ", dims[0], " frames, expected ", n);
        LVLA_CHECK(dims[3] == 1 || dims[3] == 3 || dims[3] == 4, where, ": obs/", key,
                   " must be (N, H, W, C) with C in {1, 3, 4}, got shape ", detail::shape_str(dims));
        LVLA_CHECK(dims[1] >= 1 && dims[2] >= 1 && dims[1] <= limits.max_image_side && dims[2] <= limits.max_image_side,
                   where, ": obs/", key, " images must be 1 to ", limits.max_image_side, " pixels a side, got shape ",
                   detail::shape_str(dims));
        const std::size_t bytes = detail::h5_checked_bytes(dims, 1, limits.max_array_bytes, where, "obs/" + key);
        detail::h5_check_storage(ds.get(), type.get(), where, "obs/" + key, limits.max_chunk_bytes);
        ImageSequence im;
        im.n = static_cast<int>(dims[0]);
        im.height = static_cast<int>(dims[1]);
        im.width = static_cast<int>(dims[2]);
        im.channels = static_cast<int>(dims[3]);
        im.data.resize(bytes);
        if (!im.data.empty())
          LVLA_CHECK(H5Dread(ds.get(), H5T_NATIVE_UINT8, H5S_ALL, H5S_ALL, H5P_DEFAULT, im.data.data()) >= 0, where,
                     ": cannot read obs/", key);
        demo.images[key] = std::move(im);
      } else {
        demo.lowdim[key] = detail::h5_read_matrix(obs.get(), key, n, where + "/obs", limits);
      }
    }
    out.demos.push_back(std::move(demo));
  }
  return out;
}

/// \brief Records env steps into a Demo with LIBERO's observation keys.
///
/// Keys: agentview_rgb, eye_in_hand_rgb (when present), joint_states (7), gripper_states (2),
/// ee_pos (3), ee_ori (3, axis-angle), ee_states (6 = ee_pos + ee_ori), ee_quat (4), robot_state
/// (Observation::state_vector: 16 features, or 2 where the env's EnvOptions::state_layout is
/// StateLayout::Gripper). Call `add(obs, action)` with the observation the action was
/// chosen from, then `finish()`.
class DemoRecorder {
 public:
  /// \brief Appends one step.
  void add(const Observation& obs, const Eigen::Matrix<double, 7, 1>& action, double reward, bool done,
           const std::vector<double>& state = {}) {
    actions_.push_back(action);
    rewards_.push_back(reward);
    dones_.push_back(done ? 1.0 : 0.0);
    if (!state.empty()) states_.push_back(state);
    const Eigen::Quaterniond q(obs.ee_quat[0], obs.ee_quat[1], obs.ee_quat[2], obs.ee_quat[3]);
    const Eigen::AngleAxisd aa(q.normalized());
    const Vec3 ori = aa.axis() * aa.angle();
    std::vector<double> row;
    push("joint_states", std::vector<double>(obs.joint_pos.data(), obs.joint_pos.data() + 7));
    push("gripper_states", {obs.gripper[0], obs.gripper[1]});
    push("ee_pos", {obs.ee_pos[0], obs.ee_pos[1], obs.ee_pos[2]});
    push("ee_ori", {ori[0], ori[1], ori[2]});
    push("ee_states", {obs.ee_pos[0], obs.ee_pos[1], obs.ee_pos[2], ori[0], ori[1], ori[2]});
    push("ee_quat", {obs.ee_quat[0], obs.ee_quat[1], obs.ee_quat[2], obs.ee_quat[3]});
    const Eigen::VectorXf sv = obs.state_vector();
    push("robot_state", std::vector<double>(sv.data(), sv.data() + sv.size()));
    if (!obs.agentview_rgb.empty()) push_image("agentview_rgb", obs, obs.agentview_rgb);
    if (!obs.wrist_rgb.empty()) push_image("eye_in_hand_rgb", obs, obs.wrist_rgb);
  }

  /// Number of steps recorded.
  int size() const { return static_cast<int>(actions_.size()); }

  /// \brief The recorded episode.
  Demo finish() const {
    Demo d;
    const long n = static_cast<long>(actions_.size());
    d.actions.resize(n, 7);
    for (long i = 0; i < n; ++i) d.actions.row(i) = actions_[static_cast<std::size_t>(i)].transpose();
    d.rewards = rewards_;
    d.dones = dones_;
    for (const auto& kv : lowdim_) {
      const long cols = n > 0 ? static_cast<long>(kv.second.size() / n) : 0;
      d.lowdim[kv.first] = Eigen::Map<const Mat<double>>(kv.second.data(), n, cols);
    }
    d.images = images_;
    if (!states_.empty()) {
      d.states.resize(n, static_cast<long>(states_[0].size()));
      for (long i = 0; i < n; ++i)
        for (long j = 0; j < d.states.cols(); ++j) d.states(i, j) = states_[static_cast<std::size_t>(i)][j];
    }
    return d;
  }

 private:
  void push(const std::string& key, const std::vector<double>& v) {
    auto& buf = lowdim_[key];
    buf.insert(buf.end(), v.begin(), v.end());
  }
  void push_image(const std::string& key, const Observation& obs, const std::vector<std::uint8_t>& px) {
    ImageSequence& im = images_[key];
    im.height = obs.image_height;
    im.width = obs.image_width;
    im.channels = 3;
    ++im.n;
    im.data.insert(im.data.end(), px.begin(), px.end());
  }

  std::vector<Eigen::Matrix<double, 7, 1>> actions_;
  std::vector<double> rewards_, dones_;
  std::vector<std::vector<double>> states_;
  std::map<std::string, std::vector<double>> lowdim_;
  std::map<std::string, ImageSequence> images_;
};

/// \brief Runs the scripted expert for one episode of `env` from `seed` and records it.
/// \param success  if not null, receives whether the episode reached the goal
inline Demo collect_expert_demo(Env& env, std::uint64_t seed, bool* success = nullptr) {
  DemoRecorder rec;
  ScriptedExpert expert;
  Observation obs = env.reset(seed);
  StepResult r;
  do {
    const std::vector<double> state = env.get_state();
    const Eigen::Matrix<double, 7, 1> a = expert.act(env);
    r = env.step(a);
    rec.add(obs, a, r.success ? 1.0 : 0.0, r.done, state);
    obs = std::move(r.obs);
  } while (!r.done);
  if (success) *success = r.success;
  return rec.finish();
}

}  // namespace sim
}  // namespace lvla
