// Minimal command-line parsing shared by the simulator examples: --key value options with
// validation and a --help text.
#pragma once

#include <algorithm>
#include <cstdlib>
#include <stdexcept>
#include <iostream>
#include <map>
#include <string>
#include <vector>

namespace sim_cli {

struct Args {
  std::map<std::string, std::string> values;
  bool help = false;
};

/// Parses `--key value` pairs; unknown keys or a missing value are errors.
inline Args parse(int argc, char** argv, const std::vector<std::string>& known) {
  Args a;
  for (int i = 1; i < argc; ++i) {
    const std::string k = argv[i];
    if (k == "--help" || k == "-h") {
      a.help = true;
      continue;
    }
    bool ok = k.rfind("--", 0) == 0;
    const std::string key = ok ? k.substr(2) : k;
    ok = ok && std::find(known.begin(), known.end(), key) != known.end();
    if (!ok) throw std::runtime_error("unknown argument '" + k + "' (see --help)");
    if (i + 1 >= argc) throw std::runtime_error("argument " + k + " needs a value");
    a.values[key] = argv[++i];
  }
  return a;
}

inline long get_int(const Args& a, const std::string& key, long def, long lo, long hi) {
  auto it = a.values.find(key);
  if (it == a.values.end()) return def;
  char* end = nullptr;
  const long v = std::strtol(it->second.c_str(), &end, 10);
  if (!end || *end != '\0' || it->second.empty())
    throw std::runtime_error("--" + key + " must be an integer, got '" + it->second + "'");
  if (v < lo || v > hi)
    throw std::runtime_error("--" + key + " must be in [" + std::to_string(lo) + ", " + std::to_string(hi) +
                             "], got " + std::to_string(v));
  return v;
}

inline std::string get_str(const Args& a, const std::string& key, const std::string& def) {
  auto it = a.values.find(key);
  return it == a.values.end() ? def : it->second;
}

}  // namespace sim_cli
