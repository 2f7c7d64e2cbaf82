// Compiled with the tests: the core module must stay free of JSON and POSIX headers (everything
// that touches files or JSON lives in lvla/io), so that a user of the core pays for neither.
#include "lvla/core/core.hpp"

#if defined(NLOHMANN_JSON_VERSION_MAJOR) || defined(_UNISTD_H) || defined(_FCNTL_H) || defined(_SYS_STAT_H)
#error "lvla/core includes a JSON or POSIX header; move that code to lvla/io"
#endif
