// Adapter files: the tensors of an AdapterSet's groups as safetensors (io/safetensors.hpp), under
// the names the adapters register. A single LoRA file holds exactly PEFT's
// `<module>.lora_A.weight` (r, in) and `<module>.lora_B.weight` (out, r) (plus metadata
// {"format": "pt"}), so safetensors.torch.load_file reads it as a PEFT state dict. Dual files add
// `<module>.lora_{A,B}_{short,long}.weight` and `lora_gate.*`; expert files
// `<module>.experts.<e>.*`, `<module>.shared.*` and `lora_router.*`. No backbone weights.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <string>

#include <nlohmann/json.hpp>

#include "lvla/io/params_io.hpp"
#include "lvla/lora/adapted_linear.hpp"

namespace lvla {

namespace detail {
// The gate's context standardisation as the metadata value "lvla.gate_context" holds
// ({"center": [Dc values], "spread": s}); "" when the gate has none (it reads raw contexts).
template <class S>
std::string gate_context_metadata(const GateBank<S>& gate) {
  if (!gate.context_normalized()) return {};
  const Vec<S>& c = gate.context_center();
  std::vector<double> center(c.data(), c.data() + c.size());
  return nlohmann::json{{"center", center}, {"spread", static_cast<double>(gate.context_spread())}}.dump();
}

// Parses a "lvla.gate_context" value for a gate whose context has `width` values; `who` starts
// every error ("VlaPolicy::load(path)").
template <class S>
void parse_gate_context_metadata(const std::string& text, Index width, const std::string& who, Vec<S>& center,
                                 S& spread) {
  try {
    const nlohmann::json n = nlohmann::json::parse(text);
    const std::vector<double> c = n.at("center").get<std::vector<double>>();
    LVLA_CHECK(static_cast<Index>(c.size()) == width, who, ": the gate context center has ", c.size(),
               " values, the gate's context has ", width);
    center.resize(static_cast<Index>(c.size()));
    for (std::size_t i = 0; i < c.size(); ++i) center(static_cast<Index>(i)) = static_cast<S>(c[i]);
    spread = static_cast<S>(n.at("spread").get<double>());
    LVLA_CHECK(center.allFinite() && std::isfinite(static_cast<double>(spread)) && spread > S(0), who,
               ": the gate context standardisation's spread must be finite and > 0, its center finite");
  } catch (const nlohmann::json::exception& e) {
    throw Error(detail::cat(who, ": bad gate context metadata: ", e.what()));
  }
}

// A decimal integer metadata value, all of it ("2abc" is refused, not read as 2).
inline long long adapter_meta_integer(const std::string& s, const char* key, const std::string& path) {
  LVLA_CHECK(!s.empty() && s.size() <= 18 && std::all_of(s.begin(), s.end(), ::isdigit), "load_adapters(", path,
             "): ", key, " must be a non-negative integer, got '", s, "'");
  return std::stoll(s);
}
}  // namespace detail

/// \brief Saves the adapter groups of `set` from `store` to `path` (atomically), as `dtype`.
/// Metadata: format=pt, lvla.adapter_kind, lvla.rank, lvla.lora_alpha, lvla.rslora, for experts
/// lvla.active_experts, and for a dual LoRA whose gate standardises its context
/// lvla.gate_context (as in policy checkpoints).
template <class S>
void save_adapters(const std::string& path, AdapterSet<S>& set, const ParamStore<S>& store,
                   Dtype dtype = native_dtype<S>()) {
  LVLA_CHECK(set.kind() != AdapterKind::None && set.size() > 0, "save_adapters(", path,
             "): the set has no adapters to save (kind '", adapter_kind_name(set.kind()), "', ",
             set.size(), " layers)");
  Metadata meta;
  meta["format"] = "pt";
  meta["lvla.adapter_kind"] = adapter_kind_name(set.kind());
  meta["lvla.rank"] = std::to_string(set.config().lora.rank);
  meta["lvla.lora_alpha"] = detail::format_double(set.config().lora.alpha);  // the load compares it to 1e-9
  meta["lvla.rslora"] = set.config().lora.rslora ? "true" : "false";
  if (set.router()) meta["lvla.active_experts"] = std::to_string(set.router()->active());
  if (set.gate() && set.gate()->context_normalized())
    meta["lvla.gate_context"] = detail::gate_context_metadata(*set.gate());
  save_params(path, store, meta, dtype, set.groups());
}

/// \brief Loads an adapter file into the adapter groups of `set` in `store`.
///
/// Every tensor of those groups must be in the file with the model's shape, and every file tensor
/// must belong to the model: a file written for other layer shapes, another rank, other modules,
/// another adapter kind or another scale (lvla.lora_alpha, lvla.rslora) throws lvla::Error naming
/// what differs, and the store is then unchanged.
/// A file without lvla metadata (e.g. written by PEFT) is accepted for a single LoRA.
template <class S>
LoadParamsReport load_adapters(const std::string& path, AdapterSet<S>& set, ParamStore<S>& store) {
  LVLA_CHECK(set.kind() != AdapterKind::None && set.size() > 0, "load_adapters(", path,
             "): the set has no adapters to load into");
  const SafetensorsContents file = safetensors_load(path);
  auto it = file.metadata.find("lvla.adapter_kind");
  if (it != file.metadata.end() || set.kind() != AdapterKind::Lora) {
    const std::string kind = it == file.metadata.end() ? std::string("<none>") : it->second;
    LVLA_CHECK(kind == adapter_kind_name(set.kind()), "load_adapters(", path,
               "): the file holds '", kind, "' adapters, the model has '",
               adapter_kind_name(set.kind()), "'");
  }
  // The rank and scale the file declares must be the model's (its tensors' shapes say the rank too).
  if (const auto r = file.metadata.find("lvla.rank"); r != file.metadata.end())
    LVLA_CHECK(detail::adapter_meta_integer(r->second, "lvla.rank", path) == set.config().lora.rank, "load_adapters(",
               path, "): the file's adapters have rank ", r->second, ", the model's ", set.config().lora.rank);
  if (const auto al = file.metadata.find("lvla.lora_alpha"); al != file.metadata.end()) {
    char* end = nullptr;
    const double v = std::strtod(al->second.c_str(), &end);
    LVLA_CHECK(!al->second.empty() && end && *end == '\0' && std::isfinite(v), "load_adapters(", path,
               "): lvla.lora_alpha must be a number, got '", al->second, "'");
    LVLA_CHECK(std::abs(v - set.config().lora.alpha) <= 1e-9 * std::max(1.0, std::abs(v)), "load_adapters(", path,
               "): the file's lora_alpha is ", al->second, ", the model's ", set.config().lora.alpha,
               " (the scale alpha / r would differ)");
  }
  if (const auto rs = file.metadata.find("lvla.rslora"); rs != file.metadata.end()) {
    LVLA_CHECK(rs->second == "true" || rs->second == "false", "load_adapters(", path,
               "): lvla.rslora must be true or false, got '", rs->second, "'");
    const bool want = set.config().lora.rslora;
    LVLA_CHECK((rs->second == "true") == want, "load_adapters(", path, "): the file's adapters were trained with rslora ",
               rs->second, ", the model's is ", want ? "true" : "false", " (the scale alpha / sqrt(r) against alpha / r "
               "would differ)");
  }
  Index active = 0;
  if (set.router()) {
    auto a = file.metadata.find("lvla.active_experts");
    LVLA_CHECK(a != file.metadata.end(), "load_adapters(", path,
               "): an experts file needs metadata lvla.active_experts");
    active = static_cast<Index>(detail::adapter_meta_integer(a->second, "lvla.active_experts", path));
    LVLA_CHECK(active >= 1 && active <= set.config().max_experts, "load_adapters(", path,
               "): lvla.active_experts must be in [1, ", set.config().max_experts, "], got ", active);
    LVLA_CHECK(set.router()->active() <= active, "load_adapters(", path, "): the file has ", active,
               " active experts, the model already has ", set.router()->active(),
               " (load into a fresh model)");
  }
  // the gate's context standardisation: the file's, or none (a file without it reads raw contexts)
  bool gate_norm = false;
  Vec<S> center;
  S spread = S(1);
  if (const auto gc = file.metadata.find("lvla.gate_context"); set.gate() && gc != file.metadata.end()) {
    detail::parse_gate_context_metadata(gc->second, set.gate()->config().context_dim,
                                        detail::cat("load_adapters(", path, ")"), center, spread);
    gate_norm = true;
  }
  LoadParamsOptions opt;
  opt.groups = set.groups();
  LoadParamsReport report = params_from_tensors(file, store, opt, path);
  if (set.router())
    while (set.router()->active() < active) set.activate_next_expert(store);
  if (GateBank<S>* g = set.gate()) {
    if (gate_norm) g->set_context_normalization(center, spread);
    else g->clear_context_normalization();
  }
  return report;
}

}  // namespace lvla
