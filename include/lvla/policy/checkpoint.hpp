// Policy checkpoints: one safetensors file with the config, the vocabulary, the normalisers, the
// gate's context standardisation and every parameter group (VlaPolicy::save, load,
// read_checkpoint_header, from_checkpoint). Written atomically; loading checks the format, the config (or, for a
// backbone, its shape) and the vocabulary. Member definitions of VlaPolicy; docs/checkpoints.md.
#pragma once

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "lvla/io/adapter_io.hpp"
#include "lvla/io/params_io.hpp"
#include "lvla/policy/vla_policy.hpp"

namespace lvla {

template <class S>
void VlaPolicy<S>::save(const std::string& path, const Metadata& extra) const {
  Metadata m = extra;
  m["lvla.format"] = kFormat;
  m["lvla.format_version"] = kFormatVersion;
  m["lvla.config"] = cfg_.to_json().dump();
  m["lvla.vocab"] = tokenizer_.to_json();
  m["lvla.normalizers"] = nlohmann::json{{"state", state_norm_.to_json()}, {"action", action_norm_.to_json()}}.dump();
  if (const GateBank<S>* g = gate(); g && g->context_normalized()) m["lvla.gate_context"] = detail::gate_context_metadata(*g);
  save_params(path, store_, m);
}

template <class S>
std::pair<PolicyConfig, WordTokenizer> VlaPolicy<S>::read_checkpoint_header(const std::string& path) {
  return read_checkpoint_header(safetensors_load(path), path);
}

template <class S>
std::unique_ptr<VlaPolicy<S>> VlaPolicy<S>::from_checkpoint(const std::string& path) {
  const SafetensorsContents f = safetensors_load(path);  // read once, for the header and the load
  const auto header = read_checkpoint_header(f, path);
  auto policy = std::make_unique<VlaPolicy<S>>(header.first, header.second);
  policy->load(f, path, false);
  return policy;
}

template <class S>
void VlaPolicy<S>::load(const std::string& path, bool backbone_only) {
  load(safetensors_load(path), path, backbone_only);
}

template <class S>
void VlaPolicy<S>::load(const SafetensorsContents& f, const std::string& path, bool backbone_only) {
  const auto header = read_checkpoint_header(f, path);
  const PolicyConfig& other = header.first;
  LVLA_CHECK(other.positions == cfg_.positions, "VlaPolicy::load(", path, "): the checkpoint was trained with rotary "
             "positions '", rotary_positions_name(other.positions), "', this model uses '",
             rotary_positions_name(cfg_.positions), "' (PolicyConfig::positions; build the model from "
             "read_checkpoint_header's config)");
  if (backbone_only) {
    LVLA_CHECK(other.backbone_shape_json() == cfg_.backbone_shape_json(), "VlaPolicy::load(", path,
               "): the checkpoint's backbone has another shape: ", other.backbone_shape_json().dump(),
               " vs this model's ", cfg_.backbone_shape_json().dump());
  } else {
    LVLA_CHECK(other.to_json() == cfg_.to_json(), "VlaPolicy::load(", path,
               "): the checkpoint was saved from another config: ", other.to_json().dump(), " vs this model's ",
               cfg_.to_json().dump());
  }
  LVLA_CHECK(header.second.words() == tokenizer_.words(), "VlaPolicy::load(", path,
             "): the checkpoint's vocabulary differs from this model's");
  // Everything is read and checked before anything is assigned: a failed load leaves the policy
  // as it was.
  const auto norms = f.metadata.find("lvla.normalizers");
  LVLA_CHECK(norms != f.metadata.end(), "VlaPolicy::load(", path, "): no 'lvla.normalizers' in its metadata");
  Normalizer sn, an;
  try {
    const nlohmann::json n = nlohmann::json::parse(norms->second);
    LVLA_CHECK(n.is_object() && n.contains("state") && n.contains("action"), "VlaPolicy::load(", path,
               "): lvla.normalizers must hold state and action");
    sn = Normalizer::from_json(n.at("state"));
    an = Normalizer::from_json(n.at("action"));
  } catch (const nlohmann::json::exception& e) {
    throw Error(detail::cat("VlaPolicy::load(", path, "): bad normaliser metadata: ", e.what()));
  } catch (const Error& e) {
    throw Error(detail::cat("VlaPolicy::load(", path, "): bad normaliser metadata: ", e.what()));
  }
  LVLA_CHECK(sn.dim() == cfg_.state_dim && an.dim() == cfg_.action_dim, "VlaPolicy::load(", path,
             "): normaliser sizes do not match the config");
  // The gate's context standardisation (absent: the gate reads raw contexts, as older files).
  bool gate_norm = false;
  Vec<S> center;
  S spread = S(1);
  const auto gc = f.metadata.find("lvla.gate_context");
  if (!backbone_only && gate() && gc != f.metadata.end()) {
    detail::parse_gate_context_metadata(gc->second, cfg_.width, detail::cat("VlaPolicy::load(", path, ")"), center,
                                        spread);
    gate_norm = true;
  }
  LoadParamsOptions opt;
  if (backbone_only) {
    opt.groups = {kBackbone};
    opt.allow_extra = true;
  }
  params_from_tensors(f, store_, opt, path);  // checks every tensor (finite included) before it writes one
  state_norm_ = sn;
  action_norm_ = an;
  if (backbone_only) return;
  if (GateBank<S>* g = gate()) {
    if (gate_norm) g->set_context_normalization(center, spread);
    else g->clear_context_normalization();
  }
}

template <class S>
std::pair<PolicyConfig, WordTokenizer> VlaPolicy<S>::read_checkpoint_header(const SafetensorsContents& f,
                                                                          const std::string& path) {
  auto get = [&](const char* key) -> const std::string& {
    auto it = f.metadata.find(key);
    LVLA_CHECK(it != f.metadata.end(), "VlaPolicy: ", path, " is not an lvla policy checkpoint (no '", key,
               "' in its metadata)");
    return it->second;
  };
  LVLA_CHECK(get("lvla.format") == kFormat, "VlaPolicy: ", path, " has format '", get("lvla.format"),
             "', expected '", kFormat, "'");
  LVLA_CHECK(get("lvla.format_version") == kFormatVersion, "VlaPolicy: ", path, " has format version ",
             get("lvla.format_version"), ", this build reads version ", kFormatVersion);
  nlohmann::json cj;
  try {
    cj = nlohmann::json::parse(get("lvla.config"));
  } catch (const nlohmann::json::exception& e) {
    throw Error(detail::cat("VlaPolicy: ", path, ": config metadata is not valid JSON: ", e.what()));
  }
  return {PolicyConfig::from_json(cj), WordTokenizer::from_json(get("lvla.vocab"))};
}

}  // namespace lvla
