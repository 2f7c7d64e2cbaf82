// A parameter store (lvla/core/param_store.hpp) as safetensors: every registered tensor under its
// module-path name, saved atomically; loading validates names, shapes and dtypes against the
// store and assigns only when everything matches (LoadParamsOptions chooses groups and whether
// extra tensors are allowed).
#pragma once

#include <algorithm>
#include <cmath>
#include <set>
#include <string>
#include <vector>

#include "lvla/core/param_store.hpp"
#include "lvla/io/safetensors.hpp"

namespace lvla {

// ---- ParamStore level ------------------------------------------------------------------------

/// \brief What load_params accepts besides an exact match of file and model.
struct LoadParamsOptions {
  bool allow_missing = false;       ///< model tensors absent from the file keep their values
  bool allow_extra = false;         ///< file tensors the model does not have are ignored
  std::vector<std::string> groups;  ///< load only tensors of these groups (empty: all groups)
  bool allow_non_finite = false;    ///< accept NaN / Inf values (refused by default, naming the tensor)
};

/// \brief What load_params did.
struct LoadParamsReport {
  std::vector<std::string> loaded;   ///< model tensors overwritten from the file
  std::vector<std::string> missing;  ///< model tensors of the selected groups not in the file
  std::vector<std::string> extra;    ///< file tensors the model does not have
  std::vector<std::string> skipped;  ///< file tensors of model groups that were not selected
  Metadata metadata;                 ///< the file's metadata
};

namespace detail {

template <class S>
std::vector<bool> select_groups(const ParamStore<S>& store, const std::vector<std::string>& groups,
                                const char* what) {
  std::vector<bool> selected(store.groups().size(), groups.empty());
  for (const std::string& g : groups) {
    LVLA_CHECK(store.has_group(g), what, ": no parameter group '", g, "' in the model");
    selected[store.group_id(g)] = true;
  }
  return selected;
}

/// The shape a parameter is stored with: [n] for a registered vector, [rows, cols] otherwise.
inline std::vector<std::uint64_t> param_shape(const ParamTensorInfo& t) {
  if (t.is_vector) return {static_cast<std::uint64_t>(t.cols)};
  return {static_cast<std::uint64_t>(t.rows), static_cast<std::uint64_t>(t.cols)};
}

inline std::string list_names(const std::vector<std::string>& names) {
  std::string s = "'" + names.front() + "'";
  if (names.size() > 1) s += detail::cat(" (and ", names.size() - 1, " more)");
  return s;
}

}  // namespace detail

/// \brief The tensors of a finalized store (all groups, or those named in `groups`) under their
/// ParamStore names, as `dtype` (F32, F64 or BF16; BF16 rounds to nearest even). A vector
/// registered as a vector has shape [n], a matrix [rows, cols].
template <class S>
TensorDict params_to_tensors(const ParamStore<S>& store, Dtype dtype = native_dtype<S>(),
                             const std::vector<std::string>& groups = {}) {
  LVLA_CHECK(store.finalized(), "params_to_tensors: the store must be finalized");
  LVLA_CHECK(dtype == Dtype::F32 || dtype == Dtype::F64 || dtype == Dtype::BF16,
             "params_to_tensors: dtype must be F32, F64 or BF16, got ", dtype_name(dtype));
  const std::vector<bool> selected = detail::select_groups(store, groups, "params_to_tensors");
  TensorDict out;
  for (const ParamTensorInfo& t : store.tensors()) {
    if (!selected[t.group]) continue;
    const S* values = store.groups()[t.group].value.data() + t.offset;
    out.push_back(make_tensor(t.name, detail::param_shape(t), values, dtype));
  }
  return out;
}

/// \brief Copies tensors into a finalized store, converting F32/F64/BF16 to S.
///
/// Validates everything before it writes anything, so a failed load leaves the store unchanged:
/// a model tensor of a selected group missing from the file (unless allow_missing), a file
/// tensor the model does not have (unless allow_extra), a shape other than the model's ([n] for
/// vectors, [rows, cols] for matrices) or a dtype that is not F32/F64/BF16 all throw
/// lvla::Error naming the tensor. File tensors of unselected groups are skipped.
/// \param source  how errors name the input (a path, or "<memory>")
template <class S>
LoadParamsReport params_from_tensors(const SafetensorsContents& file, ParamStore<S>& store,
                                     const LoadParamsOptions& options = {},
                                     const std::string& source = "<memory>") {
  const std::string where = "load_params '" + source + "'";
  LVLA_CHECK(store.finalized(), where, ": the store must be finalized");
  const std::vector<bool> selected = detail::select_groups(store, options.groups, where.c_str());
  LoadParamsReport report;
  report.metadata = file.metadata;
  std::vector<std::pair<const NamedTensor*, const ParamTensorInfo*>> todo;
  std::set<std::string> in_file;
  for (const NamedTensor& t : file.tensors) {
    in_file.insert(t.name);
    const ParamTensorInfo* info = store.find(t.name);
    if (info == nullptr) {
      report.extra.push_back(t.name);
      continue;
    }
    if (!selected[info->group]) {
      report.skipped.push_back(t.name);
      continue;
    }
    const std::vector<std::uint64_t> expected = detail::param_shape(*info);
    LVLA_CHECK(t.shape == expected, where, ": tensor '", t.name, "' has shape ",
               detail::shape_str(t.shape), ", the model expects ", detail::shape_str(expected));
    LVLA_CHECK(t.dtype == Dtype::F32 || t.dtype == Dtype::F64 || t.dtype == Dtype::BF16, where,
               ": tensor '", t.name, "' has dtype ", dtype_name(t.dtype),
               ", parameters load from F32, F64 or BF16");
    LVLA_CHECK(t.bytes.size() == t.numel() * dtype_size(t.dtype), where, ": tensor '", t.name,
               "' holds ", t.bytes.size(), " bytes, its shape needs ",
               t.numel() * dtype_size(t.dtype));
    todo.emplace_back(&t, info);
  }
  for (const ParamTensorInfo& info : store.tensors())
    if (selected[info.group] && in_file.count(info.name) == 0) report.missing.push_back(info.name);
  LVLA_CHECK(options.allow_extra || report.extra.empty(), where, ": tensor ",
             report.extra.empty() ? std::string() : detail::list_names(report.extra),
             " is in the file but not in the model (set allow_extra to ignore it)");
  LVLA_CHECK(options.allow_missing || report.missing.empty(), where, ": tensor ",
             report.missing.empty() ? std::string() : detail::list_names(report.missing),
             " of the model is missing from the file (set allow_missing to keep its value)");
  // decoded (and checked for NaN / Inf) in full before the store is touched
  std::vector<std::vector<S>> values(todo.size());
  for (std::size_t k = 0; k < todo.size(); ++k) {
    const NamedTensor& t = *todo[k].first;
    values[k].resize(static_cast<std::size_t>(t.numel()));
    detail::decode_values(t.bytes.data(), values[k].size(), t.dtype, values[k].data(), where + ": tensor '" + t.name + "'");
    if (!options.allow_non_finite)
      for (S v : values[k])
        LVLA_CHECK(std::isfinite(static_cast<double>(v)), where, ": tensor '", t.name,
                   "' holds NaN or Inf (set allow_non_finite to load it anyway)");
  }
  for (std::size_t k = 0; k < todo.size(); ++k) {
    S* dst = store.groups()[todo[k].second->group].value.data() + todo[k].second->offset;
    std::copy(values[k].begin(), values[k].end(), dst);
    report.loaded.push_back(todo[k].first->name);
  }
  return report;
}

/// \brief Saves a finalized store's parameters to `path` atomically (see params_to_tensors for
/// naming, shapes and dtypes).
/// \param groups  save only these groups (empty: all)
template <class S>
void save_params(const std::string& path, const ParamStore<S>& store, const Metadata& metadata = {},
                 Dtype dtype = native_dtype<S>(), const std::vector<std::string>& groups = {}) {
  safetensors_save(path, params_to_tensors(store, dtype, groups), metadata);
}

/// \brief Loads parameters from a safetensors file into a finalized store (see
/// params_from_tensors for the rules); the store is unchanged when it throws.
template <class S>
LoadParamsReport load_params(const std::string& path, ParamStore<S>& store,
                             const LoadParamsOptions& options = {}) {
  return params_from_tensors(safetensors_load(path), store, options, path);
}

}  // namespace lvla
