// Configuration of the pi0-style policy in miniature (paper section 3): sizes of the prefix
// encoder E_pre (image patches + instruction words), the suffix encoder E_suf (state + noised
// action chunk + flow time) and the action decoder D; the noise scheduler; the adapters and
// which linears carry them. Serialised to JSON and stored in every checkpoint.
#pragma once

#include <nlohmann/json.hpp>

#include <string>
#include <utility>
#include <vector>

#include "lvla/core/enum_names.hpp"
#include "lvla/diffusion/scheduler_config.hpp"
#include "lvla/lora/adapted_linear.hpp"
#include "lvla/nn/block.hpp"
#include "lvla/policy/normalizer.hpp"

namespace lvla {

/// \brief Which frozen prefix tokens the gate context c = Pool(E_pre(u; Theta_0)) averages.
/// `All`: every valid image and text token (the original choice). `Text`: the valid instruction
/// tokens only (they still attend to the image), a context less dominated by the shared scene.
/// On the bundled tasks the gate ended nearly task-blind with either (docs/experiments/gate-variants.md).
enum class GatePool { All, Text };

inline constexpr EnumName<GatePool> kGatePoolNames[] = {{GatePool::All, "all"}, {GatePool::Text, "text"}};

inline const char* gate_pool_name(GatePool p) { return enum_name(kGatePoolNames, p, "gate pool"); }

/// \throws lvla::Error for anything but "all" and "text".
inline GatePool gate_pool_from_name(const std::string& name) { return enum_from_name(kGatePoolNames, name, "gate pool"); }

/// \brief The rotary positions of the policy's tokens. `Index`: token j of a sequence at j,
/// padding counted (the suffix then starts after every prefix slot, padded or not). `Valid`:
/// pi0's (openpi: the cumulative count of valid tokens minus one), so the instruction's padding
/// takes no positions and the suffix starts right after the last valid prefix token, whatever
/// the padding (AttentionConfig::valid_positions). Backbones trained from now on use Valid;
/// checkpoints without the field were trained with Index and load with it.
enum class RotaryPositions { Index, Valid };

inline constexpr EnumName<RotaryPositions> kRotaryPositionsNames[] = {{RotaryPositions::Index, "index"},
                                                                      {RotaryPositions::Valid, "valid"}};

inline const char* rotary_positions_name(RotaryPositions p) { return enum_name(kRotaryPositionsNames, p, "rotary positions"); }

/// \throws lvla::Error for anything but "index" and "valid".
inline RotaryPositions rotary_positions_from_name(const std::string& name) {
  return enum_from_name(kRotaryPositionsNames, name, "rotary positions");
}

struct PolicyConfig {
  // observation
  Index image_size = 64;      ///< square camera images, RGB uint8, HWC
  Index patch = 8;            ///< patch side; (image_size / patch)^2 tokens per camera
  Index cameras = 1;          ///< 1 (agentview) or 2 (agentview + wrist)
  Index max_text_tokens = 16; ///< instruction words kept (padded / truncated)
  Index vocab_size = 2;       ///< from the tokenizer (set by VlaPolicy)
  Index state_dim = 8;        ///< robot state features
  // action
  Index action_dim = 7;       ///< delta position (the step's displacement), delta rotation, gripper
  Index horizon = 8;          ///< H, actions per chunk
  // transformer
  Index width = 128;
  Index heads = 4;
  Index prefix_layers = 4;
  Index decoder_layers = 4;
  Index mlp_hidden = 256;
  MlpKind mlp = MlpKind::GeGLU;
  NormKind norm = NormKind::RMSNorm;
  RotaryPositions positions = RotaryPositions::Valid;  ///< rotary positions (checkpoints record it)
  // flow matching (default) or DDPM / DDIM
  SchedulerConfig scheduler{};
  // normalisation of states and actions
  NormalizationKind state_normalization = NormalizationKind::ZScore;
  NormalizationKind action_normalization = NormalizationKind::Quantile;
  // adapters
  AdapterConfig adapter{};          ///< kind None: the frozen backbone alone
  bool adapt_prefix = false;        ///< also adapt the prefix encoder's attention / MLP
  bool adapt_attention = true;      ///< targets q, k, v, o
  bool adapt_mlp = true;            ///< targets up, gate, down
  bool adapt_action_mlp = true;     ///< the suffix's action-time MLP
  GatePool gate_pool = GatePool::All; ///< prefix tokens pooled into the gate context

  Index image_tokens() const { return cameras * (image_size / patch) * (image_size / patch); }
  Index prefix_tokens() const { return image_tokens() + max_text_tokens; }
  Index suffix_tokens() const { return 1 + horizon; }
  Index patch_features() const { return patch * patch * 3; }

  BlockConfig block() const {
    BlockConfig b;
    b.dim = width;
    b.heads = heads;
    b.mlp_hidden = mlp_hidden;
    b.mlp = mlp;
    b.norm.kind = norm;
    b.norm.eps = 1e-6;
    b.rotary = true;
    b.valid_positions = positions == RotaryPositions::Valid;
    return b;
  }

  static constexpr Index kMaxSize = Index(1) << 20;          ///< bound of any one size field in a file
  static constexpr double kMaxParameters = double(1 << 30);  ///< scalars a config may ask for (4 GiB as float)

  /// \brief Scalars of the backbone and the action expert this config asks for, adapters aside
  /// (an estimate from the layer shapes, exact to within the norms and biases).
  double parameter_estimate() const {
    const double w = static_cast<double>(width), m = static_cast<double>(mlp_hidden);
    const double per_block = 4.0 * w * w + 3.0 * w * m + 8.0 * w;
    return static_cast<double>(prefix_layers + decoder_layers) * per_block + static_cast<double>(vocab_size) * w +
           static_cast<double>(image_tokens()) * w + static_cast<double>(patch * patch * 3) * w +
           4.0 * w * w + static_cast<double>(state_dim + action_dim) * w;
  }

  void validate() const {
    auto bounded = [](const char* name, Index v, Index hi) {
      LVLA_CHECK(v <= hi, "PolicyConfig: ", name, " ", v, " is above the limit ", hi);
    };
    bounded("image_size", image_size, 4096);
    bounded("width", width, 16384);
    bounded("mlp_hidden", mlp_hidden, 65536);
    bounded("max_text_tokens", max_text_tokens, 4096);
    bounded("vocab_size", vocab_size, Index(1) << 22);
    bounded("prefix_layers", prefix_layers, 256);
    bounded("decoder_layers", decoder_layers, 256);
    bounded("horizon", horizon, 4096);
    bounded("state_dim", state_dim, 4096);
    bounded("action_dim", action_dim, 4096);
    LVLA_CHECK(image_size > 0 && patch > 0 && image_size % patch == 0, "PolicyConfig: image_size ",
               image_size, " must be a positive multiple of patch ", patch);
    bounded("prefix tokens", prefix_tokens(), 65536);
    LVLA_CHECK(parameter_estimate() <= kMaxParameters, "PolicyConfig: the model would have about ",
               parameter_estimate(), " parameters, above the limit of ", kMaxParameters, " (width ", width,
               ", mlp_hidden ", mlp_hidden, ", ", prefix_layers + decoder_layers, " layers, vocabulary ", vocab_size, ")");
    LVLA_CHECK(cameras == 1 || cameras == 2, "PolicyConfig: cameras must be 1 or 2, got ", cameras);
    LVLA_CHECK(max_text_tokens > 0, "PolicyConfig: max_text_tokens must be > 0, got ", max_text_tokens);
    LVLA_CHECK(vocab_size >= 2, "PolicyConfig: vocab_size must be >= 2, got ", vocab_size);
    LVLA_CHECK(state_dim > 0 && action_dim > 0 && horizon > 0, "PolicyConfig: state_dim, action_dim and horizon must be > 0");
    LVLA_CHECK(prefix_layers > 0 && decoder_layers > 0, "PolicyConfig: layer counts must be > 0");
    block().validate("PolicyConfig");
    scheduler_config_validate(scheduler);
    LVLA_CHECK(adapter.kind != AdapterKind::Custom, "PolicyConfig: adapter kind 'custom' cannot be named by a ",
               "policy config (a checkpoint could not rebuild it); use none, lora, dual_lora or experts");
    AdapterConfig a = adapter;
    a.context_dim = width;
    a.validate("PolicyConfig: adapter");
  }

  /// \brief The integer sizes and the flags that to_json / from_json write and read as they are,
  /// under their own names (one list, so the two cannot drift apart).
  static const std::vector<std::pair<const char*, Index PolicyConfig::*>>& size_fields() {
    static const std::vector<std::pair<const char*, Index PolicyConfig::*>> f = {
        {"image_size", &PolicyConfig::image_size},   {"patch", &PolicyConfig::patch},
        {"cameras", &PolicyConfig::cameras},         {"max_text_tokens", &PolicyConfig::max_text_tokens},
        {"vocab_size", &PolicyConfig::vocab_size},   {"state_dim", &PolicyConfig::state_dim},
        {"action_dim", &PolicyConfig::action_dim},   {"horizon", &PolicyConfig::horizon},
        {"width", &PolicyConfig::width},             {"heads", &PolicyConfig::heads},
        {"prefix_layers", &PolicyConfig::prefix_layers}, {"decoder_layers", &PolicyConfig::decoder_layers},
        {"mlp_hidden", &PolicyConfig::mlp_hidden}};
    return f;
  }
  static const std::vector<std::pair<const char*, bool PolicyConfig::*>>& flag_fields() {
    static const std::vector<std::pair<const char*, bool PolicyConfig::*>> f = {
        {"adapt_prefix", &PolicyConfig::adapt_prefix}, {"adapt_attention", &PolicyConfig::adapt_attention},
        {"adapt_mlp", &PolicyConfig::adapt_mlp},       {"adapt_action_mlp", &PolicyConfig::adapt_action_mlp}};
    return f;
  }

  nlohmann::json to_json() const {
    nlohmann::json j;
    for (const auto& f : size_fields()) j[f.first] = this->*f.second;
    for (const auto& f : flag_fields()) j[f.first] = this->*f.second;
    j["mlp"] = static_cast<int>(mlp);
    j["norm"] = static_cast<int>(norm);
    j["positions"] = rotary_positions_name(positions);
    j["scheduler"] = {{"kind", scheduler_kind_name(scheduler.kind)},
                      {"inference_steps", scheduler.inference_steps},
                      {"train_steps", scheduler.train_steps},
                      {"beta_schedule", static_cast<int>(scheduler.beta_schedule)},
                      {"beta_start", scheduler.beta_start},
                      {"beta_end", scheduler.beta_end},
                      {"cosine_offset", scheduler.cosine_offset},
                      {"max_beta", scheduler.max_beta},
                      {"ddim_eta", scheduler.ddim_eta},
                      {"clip_denoised", scheduler.clip_denoised},
                      {"time_beta_a", scheduler.time_beta_a},
                      {"time_beta_b", scheduler.time_beta_b},
                      {"time_min", scheduler.time_min}};
    j["state_normalization"] = normalization_name(state_normalization);
    j["action_normalization"] = normalization_name(action_normalization);
    j["adapter"] = {{"kind", adapter_kind_name(adapter.kind)},
                    {"rank", adapter.lora.rank},
                    {"alpha", adapter.lora.alpha},
                    {"rslora", adapter.lora.rslora},
                    {"gate_projection_dim", adapter.gate_projection_dim},
                    {"initial_alpha", adapter.initial_alpha},
                    {"max_experts", adapter.max_experts}};
    j["gate_pool"] = gate_pool_name(gate_pool);
    return j;
  }

  /// \brief Reads to_json's output strictly: integers must be JSON integers (8.9 or 2^32 + 5
  /// are refused, not truncated), enums in range, flags booleans; then validate() bounds every
  /// size, so a file cannot make the model allocate what it declares.
  static PolicyConfig from_json(const nlohmann::json& j) {
    auto integer = [](const nlohmann::json& o, const char* key, long long lo, long long hi) -> long long {
      LVLA_CHECK(o.is_object() && o.contains(key), "PolicyConfig: missing field '", key, "'");
      const nlohmann::json& v = o.at(key);
      LVLA_CHECK(v.is_number_integer(), "PolicyConfig: '", key, "' must be an integer, got ", v.dump());
      const long long x = v.get<long long>();
      LVLA_CHECK(x >= lo && x <= hi, "PolicyConfig: '", key, "' must be in [", lo, ", ", hi, "], got ", v.dump());
      return x;
    };
    auto boolean = [](const nlohmann::json& o, const char* key) {
      LVLA_CHECK(o.is_object() && o.contains(key) && o.at(key).is_boolean(), "PolicyConfig: '", key,
                 "' must be true or false");
      return o.at(key).get<bool>();
    };
    try {
      PolicyConfig c;
      for (const auto& f : size_fields()) c.*f.second = static_cast<Index>(integer(j, f.first, 0, kMaxSize));
      for (const auto& f : flag_fields()) c.*f.second = boolean(j, f.first);
      // Files from before the field, and the frame every policy has now, are "delta"; the goal
      // and waypoint frames were retired (docs/experiments/goal-position-actions.md and
      // waypoint-actions.md; commit 5277d53 still reads them).
      const std::string frame = j.value("action_frame", std::string("delta"));
      LVLA_CHECK(frame == "delta", "PolicyConfig: action_frame '", frame, "' was retired; this version reads ",
                 "delta-action checkpoints only (commit 5277d53 reads the others)");
      c.mlp = static_cast<MlpKind>(integer(j, "mlp", 0, static_cast<int>(MlpKind::SwiGLU)));
      c.norm = static_cast<NormKind>(integer(j, "norm", 0, static_cast<int>(NormKind::RMSNorm)));
      // files from before the field were trained with positions by index
      c.positions = rotary_positions_from_name(j.value("positions", std::string("index")));
      const nlohmann::json& s = j.at("scheduler");
      c.scheduler.kind = scheduler_kind_from_name(s.at("kind").get<std::string>());
      c.scheduler.inference_steps = static_cast<int>(integer(s, "inference_steps", 1, 100000));
      c.scheduler.train_steps = static_cast<int>(integer(s, "train_steps", 1, 1000000));
      c.scheduler.beta_schedule =
          static_cast<BetaSchedule>(integer(s, "beta_schedule", 0, static_cast<int>(BetaSchedule::Cosine)));
      c.scheduler.beta_start = s.at("beta_start").get<double>();
      c.scheduler.beta_end = s.at("beta_end").get<double>();
      c.scheduler.ddim_eta = s.at("ddim_eta").get<double>();
      // files from before these fields were written with the defaults (no run changed them)
      const SchedulerConfig d{};
      auto real = [&s](const char* key, double fallback) {
        if (!s.contains(key)) return fallback;
        LVLA_CHECK(s.at(key).is_number(), "PolicyConfig: scheduler '", key, "' must be a number, got ",
                   s.at(key).dump());
        return s.at(key).get<double>();
      };
      c.scheduler.cosine_offset = real("cosine_offset", d.cosine_offset);
      c.scheduler.max_beta = real("max_beta", d.max_beta);
      c.scheduler.clip_denoised = real("clip_denoised", d.clip_denoised);
      c.scheduler.time_beta_a = real("time_beta_a", d.time_beta_a);
      c.scheduler.time_beta_b = real("time_beta_b", d.time_beta_b);
      c.scheduler.time_min = real("time_min", d.time_min);
      c.state_normalization = normalization_from_name(j.at("state_normalization").get<std::string>());
      c.action_normalization = normalization_from_name(j.at("action_normalization").get<std::string>());
      const nlohmann::json& a = j.at("adapter");
      c.adapter.kind = adapter_kind_from_name(a.at("kind").get<std::string>());
      c.adapter.lora.rank = static_cast<Index>(integer(a, "rank", 0, kMaxSize));
      c.adapter.lora.alpha = a.at("alpha").get<double>();
      c.adapter.lora.rslora = boolean(a, "rslora");
      c.adapter.gate_projection_dim = static_cast<Index>(integer(a, "gate_projection_dim", 0, kMaxSize));
      c.adapter.initial_alpha = a.at("initial_alpha").get<double>();
      c.adapter.max_experts = static_cast<Index>(integer(a, "max_experts", 0, 1024));
      c.gate_pool = gate_pool_from_name(j.value("gate_pool", std::string("all")));  // older files: all
      c.validate();
      return c;
    } catch (const nlohmann::json::exception& e) {
      throw Error(detail::cat("PolicyConfig: invalid or incomplete JSON: ", e.what()));
    }
  }

  /// \brief The backbone's shape (what a checkpoint's weights must match), adapters excluded.
  nlohmann::json backbone_shape_json() const {
    nlohmann::json j = to_json();
    j.erase("adapter");
    j.erase("adapt_prefix");
    j.erase("adapt_attention");
    j.erase("adapt_mlp");
    j.erase("adapt_action_mlp");
    j.erase("gate_pool");
    j.erase("scheduler");
    return j;
  }
};

}  // namespace lvla
