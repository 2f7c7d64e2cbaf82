// lvla::Error and the argument checks every public entry point uses.
//
// Every public function validates its inputs and throws lvla::Error with a message that names
// the argument, the expected value and the actual value, so a caller can act on it. Nothing in
// the library aborts or reads out of bounds on bad input.
#pragma once

#include <cstdio>
#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>

namespace lvla {

/// \brief The one exception type of the library (derived from std::runtime_error).
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

namespace detail {

/// Concatenates any streamable values into one message string.
template <class... Args>
std::string cat(Args&&... args) {
  std::ostringstream os;
  (os << ... << std::forward<Args>(args));
  return os.str();
}

/// A double with every digit ("%.17g": parses back to the same bits), for metadata and CSV.
inline std::string format_double(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", x);
  return buf;
}

}  // namespace detail

/// Throws lvla::Error built from the streamed message parts when `cond` is false.
#define LVLA_CHECK(cond, ...)                                       \
  do {                                                              \
    if (!(cond)) throw ::lvla::Error(::lvla::detail::cat(__VA_ARGS__)); \
  } while (0)

/// \brief Throws unless a matrix argument has the expected shape.
/// \param what   name the user knows the argument by, e.g. "linear_forward: x"
inline void check_shape(const char* what, long rows, long cols, long expected_rows,
                        long expected_cols) {
  if (rows != expected_rows || cols != expected_cols)
    throw Error(detail::cat(what, ": expected shape (", expected_rows, ", ", expected_cols,
                            "), got (", rows, ", ", cols, ")"));
}

/// \brief Throws unless a matrix argument has `expected_cols` columns (any number of rows).
inline void check_cols(const char* what, long cols, long expected_cols) {
  if (cols != expected_cols)
    throw Error(detail::cat(what, ": expected ", expected_cols, " columns, got ", cols));
}

/// \brief Throws unless `value > 0`.
template <class T>
void check_positive(const char* what, T value) {
  if (!(value > T(0))) throw Error(detail::cat(what, ": must be > 0, got ", value));
}

/// \brief Throws unless `value >= 0` (and not NaN).
template <class T>
void check_non_negative(const char* what, T value) {
  if (!(value >= T(0))) throw Error(detail::cat(what, ": must be >= 0, got ", value));
}

}  // namespace lvla
