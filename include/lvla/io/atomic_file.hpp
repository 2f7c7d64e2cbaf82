// Atomic file writes: the bytes go to a temporary file in the target's directory, which is
// flushed, fsync'ed and renamed over the target, so a reader or a crash sees either the old file
// or the new one whole, never a part. Checkpoints, results and reports are all written this way.
#pragma once

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include "lvla/core/error.hpp"

namespace lvla {

namespace detail {

/// Exit status of a process killed by an injected fault.
inline constexpr int kFaultExitCode = 75;

/// The fault-injection hook of every durable write (write_file_atomic and a snapshot's
/// publication), for the crash tests (docs/reliability.md). Off unless the environment sets
///  - LVLA_FAULT_AT_WRITE=N: the N-th durable write of the process (1-based) ends the process
///    midway (half of the bytes in the temporary, nothing renamed, exit status 75), as a kill
///    or a power cut would; LVLA_FAULT_AT_WRITE=N:enospc fails it with ENOSPC instead (a full
///    disk: the write throws lvla::Error and the process goes on);
///  - LVLA_FAULT_LOG=path: every durable write appends "<n> <target>" to `path` (to count them).
/// Returns 0 (go on), 1 (die midway) or 2 (fail with ENOSPC).
inline int fault_point(const std::string& target) {
  struct Plan {
    long at = 0;
    bool enospc = false;
    const char* log = nullptr;
  };
  static const Plan plan = [] {
    Plan p;
    if (const char* a = std::getenv("LVLA_FAULT_AT_WRITE")) {
      char* end = nullptr;
      p.at = std::strtol(a, &end, 10);
      p.enospc = end && std::strcmp(end, ":enospc") == 0;
    }
    p.log = std::getenv("LVLA_FAULT_LOG");
    return p;
  }();
  if (plan.at <= 0 && !plan.log) return 0;
  static std::atomic<long> writes{0};
  const long n = ++writes;
  if (plan.log) {
    if (std::FILE* f = std::fopen(plan.log, "a")) {
      std::fprintf(f, "%ld %s\n", n, target.c_str());
      std::fclose(f);
    }
  }
  if (n != plan.at) return 0;
  return plan.enospc ? 2 : 1;
}

}  // namespace detail

/// \brief Writes `size` bytes from `data` to `path` atomically.
///
/// The temporary file, `.<name>.tmp-<pid>-<n>` beside `path`, is distinct per process and per
/// call, so several threads or processes may write into one folder at once (the last rename
/// wins). The directory is fsync'ed after the rename, best effort. `who` starts every error
/// message (the caller's name, e.g. "safetensors").
/// \throws lvla::Error when `path` is empty or names a directory, or when creating, writing or
/// renaming the temporary fails; the temporary is then removed and an existing `path` is left
/// as it was. The directory must exist.
inline void write_file_atomic(const std::string& path, const void* data, std::size_t size,
                              const std::string& who = "write_file_atomic") {
  LVLA_CHECK(!path.empty(), who, ": output path must not be empty");
  LVLA_CHECK(data != nullptr || size == 0, who, ": no data to write to '", path, "'");
  const std::size_t slash = path.find_last_of('/');
  const std::string dir = slash == std::string::npos ? std::string(".") : path.substr(0, slash + 1);
  const std::string base = slash == std::string::npos ? path : path.substr(slash + 1);
  LVLA_CHECK(!base.empty(), who, ": output path '", path, "' names a directory, not a file");
  static std::atomic<std::uint64_t> counter{0};  // distinct names for concurrent writes
  const std::string tmp = (slash == std::string::npos ? std::string() : dir) + "." + base + ".tmp-" +
                          std::to_string(::getpid()) + "-" + std::to_string(++counter);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd < 0)
    throw Error(detail::cat(who, ": cannot create temporary file '", tmp, "' for '", path, "': ",
                            std::strerror(errno)));
  auto fail = [&](const char* step) {
    const int err = errno;
    ::close(fd);
    ::unlink(tmp.c_str());
    throw Error(detail::cat(who, ": writing '", path, "' failed at ", step, ": ", std::strerror(err),
                            " (the existing file, if any, is unchanged)"));
  };
  const char* bytes = static_cast<const char*>(data);
  std::size_t done = 0;
  const int fault = detail::fault_point(path);
  if (fault == 1) {  // an injected crash: half the bytes, no rename (the temporary stays behind)
    if (::write(fd, bytes, size / 2) < 0) {}
    ::_exit(detail::kFaultExitCode);
  }
  if (fault == 2) {
    errno = ENOSPC;
    fail("write");
  }
  while (done < size) {
    const ssize_t w = ::write(fd, bytes + done, size - done);
    if (w < 0) {
      if (errno == EINTR) continue;
      fail("write");
    }
    done += static_cast<std::size_t>(w);
  }
  if (::fsync(fd) != 0) fail("fsync");
  if (::close(fd) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    throw Error(detail::cat(who, ": writing '", path, "' failed at close: ", std::strerror(err),
                            " (the existing file, if any, is unchanged)"));
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    throw Error(detail::cat(who, ": cannot rename '", tmp, "' to '", path, "': ", std::strerror(err),
                            " (the existing file, if any, is unchanged)"));
  }
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::fsync(dfd);  // makes the rename durable; failure here cannot undo it, so it is not fatal
    ::close(dfd);
  }
}

/// \brief Writes `text` to `path` atomically (write_file_atomic).
inline void write_file_atomic(const std::string& path, const std::string& text,
                              const std::string& who = "write_file_atomic") {
  write_file_atomic(path, text.data(), text.size(), who);
}

}  // namespace lvla
