// Names of enum values, both ways, from one table per enum: enum_name(table, value) and
// enum_from_name(table, text) (which throws lvla::Error naming the known names). A table may give
// one value several names (aliases); enum_name returns the first.
#pragma once

#include <cstddef>
#include <string>

#include "lvla/core/error.hpp"

namespace lvla {

template <class E>
struct EnumName {
  E value;
  const char* name;
};

/// \brief The first name of `value` in `table`; throws for a value the table does not hold.
template <class E, std::size_t N>
const char* enum_name(const EnumName<E> (&table)[N], E value, const char* what) {
  for (const EnumName<E>& e : table)
    if (e.value == value) return e.name;
  throw Error(detail::cat("invalid ", what, " value ", static_cast<long>(value)));
}

/// \brief The value named `name`; throws "unknown <what> '<name>' (<known names>)" otherwise.
template <class E, std::size_t N>
E enum_from_name(const EnumName<E> (&table)[N], const std::string& name, const char* what) {
  for (const EnumName<E>& e : table)
    if (name == e.name) return e.value;
  std::string known;
  for (const EnumName<E>& e : table) known += (known.empty() ? "" : ", ") + std::string(e.name);
  throw Error(detail::cat("unknown ", what, " '", name, "' (", known, ")"));
}

}  // namespace lvla
