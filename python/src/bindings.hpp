// Shared pieces of the Python extension `lvla` (python/src/*.cpp): the checks every NumPy input
// goes through, zero-copy NumPy views of library-owned buffers, the lock that keeps one object
// to one C++ call at a time, and the JSON -> Python conversion. See docs/python.md.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "lvla/core/error.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla_python {

namespace py = pybind11;

/// The module's submodule builders (one per translation unit).
void bind_sim(py::module_& m);
void bind_lora(py::module_& m);
void bind_policy(py::module_& m);
void bind_lifelong(py::module_& m);
void bind_sim_timing_into(py::module_& m);

/// "(2, 3)" for a NumPy shape.
inline std::string shape_text(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
  if (a.ndim() == 1) s += ",";
  return s + ")";
}

inline std::string shape_text(const std::vector<py::ssize_t>& shape) {
  std::string s = "(";
  for (std::size_t i = 0; i < shape.size(); ++i)
    s += (i ? ", " : "") + (shape[i] < 0 ? std::string("n") : std::to_string(shape[i]));
  if (shape.size() == 1) s += ",";
  return s + ")";
}

template <class T>
const char* dtype_name() {
  if (std::is_same<T, std::uint8_t>::value) return "uint8";
  if (std::is_same<T, float>::value) return "float32";
  if (std::is_same<T, double>::value) return "float64";
  return "?";
}

/// \brief `obj` as a C-contiguous NumPy array of element type T and shape `shape` (-1: any
/// size), without a copy. A NumPy array of another dtype, another shape or a non-contiguous
/// layout is refused with lvla::Error naming `what`; anything that is not an ndarray (a list, a
/// tuple) is converted to T first when `convert_sequences` (a copy: it is a new array anyway).
template <class T>
py::array_t<T> input_array(const py::handle& obj, const std::string& what, const std::vector<py::ssize_t>& shape,
                           bool convert_sequences = true) {
  py::array arr;
  if (py::isinstance<py::array>(obj)) {
    arr = py::reinterpret_borrow<py::array>(obj);
    if (!arr.dtype().is(py::dtype::of<T>()))
      throw lvla::Error(lvla::detail::cat(what, ": expected a ", dtype_name<T>(), " array, got dtype ",
                                          py::str(arr.dtype()).cast<std::string>(), " (convert it with .astype(np.",
                                          dtype_name<T>(), "); no implicit conversion is made)"));
  } else {
    if (!convert_sequences || obj.is_none())
      throw lvla::Error(lvla::detail::cat(what, ": expected a NumPy ", dtype_name<T>(), " array of shape ",
                                          shape_text(shape), ", got ", py::str(obj.get_type()).cast<std::string>()));
    try {
      arr = py::array_t<T, py::array::c_style>(py::module_::import("numpy").attr("asarray")(obj, py::dtype::of<T>()));
    } catch (const py::error_already_set& e) {
      throw lvla::Error(lvla::detail::cat(what, ": cannot read it as a ", dtype_name<T>(), " array: ", e.what()));
    }
  }
  bool ok = arr.ndim() == static_cast<py::ssize_t>(shape.size());
  for (std::size_t i = 0; ok && i < shape.size(); ++i) ok = shape[i] < 0 || arr.shape(static_cast<py::ssize_t>(i)) == shape[i];
  if (!ok)
    throw lvla::Error(lvla::detail::cat(what, ": expected shape ", shape_text(shape), ", got ", shape_text(arr)));
  if (!(arr.flags() & py::array::c_style))
    throw lvla::Error(lvla::detail::cat(what, ": the array is not C-contiguous (a slice or a transpose?); pass "
                                        "np.ascontiguousarray(x): the data is read in place, never copied"));
  return py::reinterpret_borrow<py::array_t<T>>(arr);
}

/// \brief A NumPy array over `v`'s buffer: `v` moves into a capsule the array owns (no copy).
template <class T>
py::array_t<T> owned_array(std::vector<T>&& v, const std::vector<py::ssize_t>& shape) {
  auto* p = new std::vector<T>(std::move(v));
  py::capsule owner(p, [](void* q) { delete static_cast<std::vector<T>*>(q); });
  return py::array_t<T>(shape, p->data(), owner);
}

/// \brief A NumPy array over a row-major Eigen matrix (moved into the array's owner, no copy),
/// with `shape` (default: (rows, cols)).
template <class T>
py::array_t<T> owned_array(lvla::Mat<T>&& m, std::vector<py::ssize_t> shape = {}) {
  auto* p = new lvla::Mat<T>(std::move(m));
  if (shape.empty()) shape = {static_cast<py::ssize_t>(p->rows()), static_cast<py::ssize_t>(p->cols())};
  py::capsule owner(p, [](void* q) { delete static_cast<lvla::Mat<T>*>(q); });
  return py::array_t<T>(shape, p->data(), owner);
}

/// \brief A NumPy copy of a small fixed-size Eigen vector (robot state entries).
template <class Derived>
py::array_t<typename Derived::Scalar> copy_vector(const Eigen::MatrixBase<Derived>& v) {
  using T = typename Derived::Scalar;
  py::array_t<T> a(static_cast<py::ssize_t>(v.size()));
  auto r = a.template mutable_unchecked<1>();
  for (Eigen::Index i = 0; i < v.size(); ++i) r(i) = v(i);
  return a;
}

/// \brief A writable NumPy view of storage that `base` keeps alive (a parameter of a model).
template <class T>
py::array_t<T> view_array(T* data, const std::vector<py::ssize_t>& shape, const py::handle& base) {
  return py::array_t<T>(shape, data, base);
}

/// \brief One C++ call at a time per bound object: the GIL is released around long calls, so a
/// second Python thread could otherwise enter the same environment or workspace. The rule that
/// keeps it free of deadlocks: the GIL is never taken while the lock is held (a region that
/// releases the GIL takes the lock after releasing it and lets it go before taking the GIL back).
struct CallLock {
  std::mutex mutex;
};

/// nlohmann::json -> the equivalent Python object (dict, list, str, int, float, bool, None).
inline py::object json_to_python(const nlohmann::json& j) {
  switch (j.type()) {
    case nlohmann::json::value_t::null: return py::none();
    case nlohmann::json::value_t::boolean: return py::bool_(j.get<bool>());
    case nlohmann::json::value_t::number_integer: return py::int_(j.get<std::int64_t>());
    case nlohmann::json::value_t::number_unsigned: return py::int_(j.get<std::uint64_t>());
    case nlohmann::json::value_t::number_float: return py::float_(j.get<double>());
    case nlohmann::json::value_t::string: return py::str(j.get<std::string>());
    case nlohmann::json::value_t::array: {
      py::list l;
      for (const auto& e : j) l.append(json_to_python(e));
      return std::move(l);
    }
    case nlohmann::json::value_t::object: {
      py::dict d;
      for (auto it = j.begin(); it != j.end(); ++it) d[py::str(it.key())] = json_to_python(it.value());
      return std::move(d);
    }
    default: return py::none();
  }
}

/// The generator of a `rng` argument: an lvla.Rng (advanced in place) or an int seed (a fresh
/// Rng(seed) for this call, kept in `local`).
inline lvla::Rng* rng_argument(const py::handle& rng, lvla::Rng& local, const char* who) {
  if (py::isinstance<lvla::Rng>(rng)) return &rng.cast<lvla::Rng&>();
  if (py::isinstance<py::int_>(rng) && !py::isinstance<py::bool_>(rng)) {
    py::int_ v = py::reinterpret_borrow<py::int_>(rng);
    py::module_ op = py::module_::import("operator");
    if (op.attr("lt")(v, 0).cast<bool>() || op.attr("ge")(v, py::int_(1).attr("__lshift__")(64)).cast<bool>())
      throw lvla::Error(lvla::detail::cat(who, ": a seed must be >= 0 and < 2**64, got ", py::str(v).cast<std::string>()));
    local = lvla::Rng(v.cast<std::uint64_t>());
    return &local;
  }
  throw lvla::Error(lvla::detail::cat(who, ": rng must be an lvla.Rng or an int seed, got ",
                                      py::str(rng.get_type()).cast<std::string>()));
}

}  // namespace lvla_python
