// Snapshots: a directory of files that becomes visible whole or not at all. The files are written
// into a staging directory beside the target, a manifest with every file's size and checksum is
// written last, and one rename publishes the directory. A reader verifies the manifest before it
// trusts anything in the directory, so a crash, a full disk or a torn copy shows up as an
// invalid snapshot, never as a silently mixed one. The learner's state between tasks is one
// (Learner::save_state); lvla_lifelong keeps one per finished task. See docs/checkpoints.md.
#pragma once

#include <dirent.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "lvla/core/error.hpp"
#include "lvla/io/atomic_file.hpp"

namespace lvla {

/// \brief The name of the manifest inside every snapshot directory.
inline constexpr const char* kSnapshotManifest = "manifest.json";

namespace detail {

/// FNV-1a, 64 bits: a checksum against torn or truncated files (not against tampering).
inline std::uint64_t fnv1a64(const unsigned char* p, std::size_t n, std::uint64_t h = 14695981039346656037ull) {
  for (std::size_t i = 0; i < n; ++i) h = (h ^ p[i]) * 1099511628211ull;
  return h;
}

/// Size and FNV-1a checksum of a file; throws lvla::Error when it cannot be read.
inline std::pair<std::uint64_t, std::uint64_t> file_digest(const std::string& path, const std::string& who) {
  FILE* f = std::fopen(path.c_str(), "rb");
  LVLA_CHECK(f != nullptr, who, ": cannot read '", path, "': ", std::strerror(errno));
  std::uint64_t h = 14695981039346656037ull, size = 0;
  std::vector<unsigned char> buf(1 << 16);
  std::size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), f)) > 0) {
    h = fnv1a64(buf.data(), n, h);
    size += n;
  }
  const bool err = std::ferror(f) != 0;
  std::fclose(f);
  LVLA_CHECK(!err, who, ": error reading '", path, "'");
  return {size, h};
}

inline std::string hex64(std::uint64_t v) {
  char b[17];
  std::snprintf(b, sizeof b, "%016llx", static_cast<unsigned long long>(v));
  return b;
}

inline void fsync_dir(const std::string& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd >= 0) {
    ::fsync(fd);
    ::close(fd);
  }
}

// The pid in a temporary's name ".<name>.tmp-<pid>-<n>" or ".<name>.staging-<pid>-<n>", or 0.
inline long temporary_pid(const std::string& name) {
  if (name.empty() || name[0] != '.') return 0;
  for (const char* tag : {".tmp-", ".staging-", ".old-"}) {
    const std::size_t at = name.rfind(tag);
    if (at == std::string::npos) continue;
    const std::string rest = name.substr(at + std::strlen(tag));
    const std::size_t dash = rest.find('-');
    const std::string pid = rest.substr(0, dash);
    if (pid.empty() || pid.size() > 9 || !std::all_of(pid.begin(), pid.end(), ::isdigit)) return 0;
    return std::stol(pid);
  }
  return 0;
}

}  // namespace detail

/// \brief Removes the temporaries that dead processes left in `dir` (files and staging
/// directories named `.<name>.tmp-<pid>-<n>`, `.<name>.staging-<pid>-<n>`, `.<name>.old-<pid>-<n>`
/// whose process no longer runs); returns the names removed. Temporaries of live processes,
/// this one included, are left alone. A missing `dir` is no error.
inline std::vector<std::string> remove_stale_temporaries(const std::string& dir) {
  std::vector<std::string> removed;
  std::error_code ec;
  if (!std::filesystem::is_directory(dir, ec)) return removed;
  for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    const long pid = detail::temporary_pid(name);
    if (pid <= 0) continue;
    if (pid == static_cast<long>(::getpid())) continue;
    if (::kill(static_cast<pid_t>(pid), 0) == 0 || errno != ESRCH) continue;  // alive (or not ours to judge)
    std::error_code rm;
    std::filesystem::remove_all(e.path(), rm);
    if (!rm) removed.push_back(name);
  }
  return removed;
}

/// \brief Writes a snapshot directory that appears whole or not at all.
///
/// Write the files into staging() (through write_file_atomic or any writer), then commit(): it
/// writes the manifest (every regular file's name, size and FNV-1a checksum, plus `info`),
/// fsyncs and renames the staging directory to `dir`. An existing `dir` is replaced: it is moved
/// aside first and removed after the rename, so for a moment only the aside copy exists; give
/// each snapshot its own name (as lvla_lifelong does, one per task) where that matters.
/// Destroying an uncommitted writer removes the staging directory.
class SnapshotWriter {
 public:
  explicit SnapshotWriter(std::string dir, std::string who = "snapshot") : dir_(std::move(dir)), who_(std::move(who)) {
    while (dir_.size() > 1 && dir_.back() == '/') dir_.pop_back();
    LVLA_CHECK(!dir_.empty(), who_, ": snapshot directory must not be empty");
    const std::filesystem::path p(dir_);
    const std::filesystem::path parent = p.has_parent_path() ? p.parent_path() : std::filesystem::path(".");
    std::error_code ec;
    std::filesystem::create_directories(parent, ec);
    LVLA_CHECK(std::filesystem::is_directory(parent), who_, ": cannot create the folder '", parent.string(),
               "' for snapshot '", dir_, "'", ec ? ": " + ec.message() : std::string());
    static std::atomic<std::uint64_t> counter{0};
    staging_ = (parent / ("." + p.filename().string() + ".staging-" + std::to_string(::getpid()) + "-" +
                          std::to_string(++counter)))
                   .string();
    std::filesystem::create_directory(staging_, ec);
    LVLA_CHECK(!ec, who_, ": cannot create the staging folder '", staging_, "': ", ec.message());
  }
  SnapshotWriter(const SnapshotWriter&) = delete;
  SnapshotWriter& operator=(const SnapshotWriter&) = delete;
  ~SnapshotWriter() {
    if (!committed_) {
      std::error_code ec;
      std::filesystem::remove_all(staging_, ec);
    }
  }

  /// \brief The folder to write the snapshot's files into.
  const std::string& staging() const { return staging_; }
  /// \brief staging() + "/" + name.
  std::string file(const std::string& name) const { return staging_ + "/" + name; }
  /// \brief Where the snapshot appears on commit.
  const std::string& dir() const { return dir_; }

  /// \brief Writes the manifest and publishes the snapshot at dir(); throws lvla::Error (the
  /// previous snapshot at dir(), if any, is then intact) when a step fails.
  void commit(const nlohmann::json& info = nlohmann::json::object()) {
    LVLA_CHECK(!committed_, who_, ": snapshot '", dir_, "' committed twice");
    nlohmann::json files = nlohmann::json::object();
    std::vector<std::string> names;
    for (const auto& e : std::filesystem::directory_iterator(staging_)) {
      const std::string name = e.path().filename().string();
      LVLA_CHECK(e.is_regular_file(), who_, ": snapshot '", dir_, "' may hold plain files only, '", name, "' is not one");
      if (name[0] == '.' || name == kSnapshotManifest) continue;  // a writer's leftover temporary
      names.push_back(name);
    }
    std::sort(names.begin(), names.end());
    for (const std::string& name : names) {
      const auto d = detail::file_digest(staging_ + "/" + name, who_);
      files[name] = {{"bytes", d.first}, {"fnv1a64", detail::hex64(d.second)}};
    }
    nlohmann::json m;
    m["format"] = "lvla.snapshot";
    m["version"] = 1;
    m["info"] = info;
    m["files"] = files;
    write_file_atomic(staging_ + "/" + kSnapshotManifest, m.dump(2), who_);
    detail::fsync_dir(staging_);
    const int fault = detail::fault_point(dir_);
    if (fault == 1) ::_exit(detail::kFaultExitCode);
    LVLA_CHECK(fault != 2, who_, ": cannot publish snapshot '", dir_, "': ", std::strerror(ENOSPC),
               " (injected fault; the previous snapshot, if any, is unchanged)");
    std::error_code ec;
    std::string aside;
    if (std::filesystem::exists(dir_, ec)) {
      const std::filesystem::path p(dir_);
      aside = ((p.has_parent_path() ? p.parent_path() : std::filesystem::path(".")) /
               ("." + p.filename().string() + ".old-" + std::to_string(::getpid()) + "-0"))
                  .string();
      std::filesystem::remove_all(aside, ec);
      std::filesystem::rename(dir_, aside, ec);
      LVLA_CHECK(!ec, who_, ": cannot move the previous snapshot '", dir_, "' aside: ", ec.message());
    }
    std::filesystem::rename(staging_, dir_, ec);
    if (ec) {
      if (!aside.empty()) std::filesystem::rename(aside, dir_);  // put the previous one back
      throw Error(detail::cat(who_, ": cannot publish snapshot '", dir_, "': ", ec.message()));
    }
    committed_ = true;
    const std::filesystem::path p(dir_);
    detail::fsync_dir(p.has_parent_path() ? p.parent_path().string() : std::string("."));
    if (!aside.empty()) std::filesystem::remove_all(aside, ec);
  }

 private:
  std::string dir_, who_, staging_;
  bool committed_ = false;
};

/// \brief Checks that `dir` is a complete snapshot: its manifest parses and every file it lists
/// is there with its size and checksum. Returns the manifest's `info`.
/// \throws lvla::Error saying what is missing or damaged.
inline nlohmann::json snapshot_verify(const std::string& dir, const std::string& who = "snapshot") {
  const std::string mpath = dir + "/" + kSnapshotManifest;
  std::error_code ec;
  LVLA_CHECK(std::filesystem::is_directory(dir, ec), who, ": no snapshot at '", dir, "'");
  LVLA_CHECK(std::filesystem::is_regular_file(mpath, ec), who, ": '", dir, "' is not a complete snapshot (no ",
             kSnapshotManifest, ": written by an interrupted save or an older version)");
  nlohmann::json m;
  try {
    std::FILE* f = std::fopen(mpath.c_str(), "rb");
    LVLA_CHECK(f != nullptr, who, ": cannot read '", mpath, "'");
    std::string text;
    char buf[4096];
    std::size_t n;
    while ((n = std::fread(buf, 1, sizeof buf, f)) > 0 && text.size() < (1u << 24)) text.append(buf, n);
    std::fclose(f);
    m = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw Error(detail::cat(who, ": '", mpath, "' is not valid JSON: ", e.what()));
  }
  LVLA_CHECK(m.is_object() && m.contains("format") && m["format"].is_string() &&
                 m["format"].get<std::string>() == "lvla.snapshot" && m.contains("files") &&
                 m["files"].is_object() && m.contains("info"),
             who, ": '", mpath, "' is not an lvla snapshot manifest");
  for (const auto& kv : m["files"].items()) {
    const std::string& name = kv.key();
    LVLA_CHECK(!name.empty() && name.find('/') == std::string::npos && name != "." && name != "..", who, ": '", mpath,
               "' lists a bad file name '", name, "'");
    const nlohmann::json& e = kv.value();
    LVLA_CHECK(e.is_object() && e.contains("bytes") && e["bytes"].is_number_unsigned() && e.contains("fnv1a64") &&
                   e["fnv1a64"].is_string(),
               who, ": '", mpath, "': the entry of '", name, "' is malformed");
    const std::string path = dir + "/" + name;
    LVLA_CHECK(std::filesystem::is_regular_file(path, ec), who, ": snapshot '", dir, "' lacks '", name, "'");
    const auto d = detail::file_digest(path, who);
    LVLA_CHECK(d.first == e["bytes"].get<std::uint64_t>() && detail::hex64(d.second) == e["fnv1a64"].get<std::string>(),
               who, ": '", path, "' is damaged (", d.first, " bytes, checksum ", detail::hex64(d.second),
               "; the manifest says ", e["bytes"].get<std::uint64_t>(), " bytes, ", e["fnv1a64"].get<std::string>(), ")");
  }
  return m["info"];
}

/// \brief Whether `dir` is a complete snapshot; `why` gets snapshot_verify's message if not.
inline bool snapshot_valid(const std::string& dir, std::string* why = nullptr) {
  try {
    snapshot_verify(dir);
    return true;
  } catch (const Error& e) {
    if (why) *why = e.what();
    return false;
  }
}

}  // namespace lvla
