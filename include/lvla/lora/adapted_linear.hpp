// Adapted linear layers and the set of them a model owns: a frozen Linear plus no adapter, a
// single LoRA, a dual gated LoRA (paper eqs. 2-6) or per-task LoRA experts with a router, the
// kind chosen by AdapterConfig so a model switches adapter kind without code changes. The set
// registers the parameter groups (single "lora"; dual "lora_short", "lora_long", "gate";
// experts "experts" and "experts.<e>"), each with its own learning rate (eta_lg < eta_sh, eq. 4),
// runs the shared gate or router once per batch and counts trainable parameters per group (the
// paper's Table 3). It trains nothing itself (see lvla/optim) and never touches W0's gradient.
//
// A new adapter kind needs no edit here: describe it as an adapter kind (the concept documented
// at CustomAdapterKind below) and build the set with AdapterSet(cfg, kind); see docs/lora.md.
#pragma once

#include <functional>
#include <memory>
#include <utility>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "lvla/core/enum_names.hpp"
#include "lvla/lora/dual_lora.hpp"
#include "lvla/lora/experts.hpp"
#include "lvla/lora/gate.hpp"
#include "lvla/lora/lora_adapter.hpp"

namespace lvla {

/// \brief Which adapter an adapted layer carries.
/// Custom: a user's own kind, given to AdapterSet as a CustomAdapterKind (no model config names it).
enum class AdapterKind { None, Lora, DualLora, Experts, Custom };

inline constexpr EnumName<AdapterKind> kAdapterKindNames[] = {
    {AdapterKind::None, "none"}, {AdapterKind::Lora, "lora"}, {AdapterKind::DualLora, "dual_lora"},
    {AdapterKind::Experts, "experts"}, {AdapterKind::Custom, "custom"}};

/// \brief "none", "lora", "dual_lora", "experts", "custom".
inline const char* adapter_kind_name(AdapterKind k) { return enum_name(kAdapterKindNames, k, "adapter kind"); }
/// \brief Parses adapter_kind_name's output; throws lvla::Error naming the known kinds.
inline AdapterKind adapter_kind_from_name(const std::string& name) {
  return enum_from_name(kAdapterKindNames, name, "adapter kind");
}

/// \brief Names of the parameter groups an AdapterSet registers.
struct AdapterGroups {
  static constexpr const char* lora = "lora";              ///< single LoRA
  static constexpr const char* short_term = "lora_short";  ///< dual: A_sh, B_sh
  static constexpr const char* long_term = "lora_long";    ///< dual: A_lg, B_lg
  static constexpr const char* gate = "gate";              ///< dual: phi, w_l, b_l
  static constexpr const char* experts = "experts";        ///< experts: router + shared adapter
  static constexpr const char* expert_prefix = "experts."; ///< experts: "experts.<e>" per expert
};

/// \brief Learning rates (and weight decay) of the adapter groups.
struct AdapterRates {
  double lora = 1e-4;        ///< single LoRA
  double short_term = 1e-4;  ///< eta_sh
  double long_term = 1e-5;   ///< eta_lg, must be < eta_sh
  double gate = 1e-4;
  double experts = 1e-4;     ///< experts, router and shared adapter
  double weight_decay = 0.0;
};

/// \brief A user's own adapter kind: what AdapterSet needs to put one adapter of it on every
/// attached Linear. The adapter concept, which the built-in kinds satisfy too:
///  - the adapter derives LinearAdapter<S>: forward_add(x, y, ctx, cache, ws) adds its
///    correction delta(x) (N, out) to y, keeping what backward needs in `cache` (never in the
///    adapter); backward(x, dy, dx, ctx, cache, ws) adds dL/dx into *dx (when not null) and its
///    parameter gradients into its own gradient views of the store, restricted to the rows the
///    replay mask ctx.replay gives it if it routes (eq. 4); both are const and allocation-free
///    once shapes are seen;
///  - `groups` are the parameter groups its tensors live in, added to the store before any
///    adapter is made (each with its learning rate, weight decay and frozen flag);
///  - `make(in, out, module, store)` builds the adapter of the Linear under module path `module`
///    with `in` inputs and `out` outputs and registers its tensors (and their gradient views) in
///    those groups, named `<module>.<tensor>`;
///  - `init(adapter, rng)` initialises one adapter once the store is finalized (an adapter
///    should start as a no-op, as LoRA's B = 0).
/// A kind with per-batch state (like the dual LoRA's gate) keeps it in a cache owned by the
/// caller, never in the adapters or the set, and makes skipping its backward an error (see
/// GateBank, GateCache and AdapterBatch).
template <class S>
struct CustomAdapterKind {
  std::string name;  ///< e.g. "ia3"; reported by AdapterSet::kind_name()
  std::vector<std::pair<std::string, ParamGroupOptions>> groups;
  std::function<std::unique_ptr<LinearAdapter<S>>(Index in, Index out, const std::string& module,
                                                  ParamStore<S>& store)>
      make;
  std::function<void(LinearAdapter<S>& adapter, Rng& rng)> init;
};

/// \brief Everything that decides the adapters of a model.
struct AdapterConfig {
  AdapterKind kind = AdapterKind::None;
  LoraConfig lora{};                 ///< rank, scale and init of every pathway
  Index context_dim = 0;             ///< Dc of the gate / router context (dual and experts)
  Index gate_projection_dim = 32;    ///< d_phi of the shared gate projection
  double initial_alpha = 0.5;        ///< alpha of a fresh gate (bias logit(initial_alpha))
  Index max_experts = 8;             ///< experts allocated up front
  AdapterRates rates{};

  void validate(const char* who) const {
    if (kind == AdapterKind::None || kind == AdapterKind::Custom) return;
    LVLA_CHECK(lora.rank > 0, who, ": LoRA rank must be > 0, got ", lora.rank);
    if (kind == AdapterKind::DualLora) {
      LVLA_CHECK(context_dim > 0, who, ": dual_lora needs context_dim > 0, got ", context_dim);
      LVLA_CHECK(rates.long_term < rates.short_term, who,
                 ": the long-term learning rate must be below the short-term one (eta_lg < "
                 "eta_sh), got eta_lg=", rates.long_term, " eta_sh=", rates.short_term);
    }
    if (kind == AdapterKind::Experts) {
      LVLA_CHECK(context_dim > 0, who, ": experts need context_dim > 0, got ", context_dim);
      LVLA_CHECK(max_experts > 0, who, ": max_experts must be > 0, got ", max_experts);
    }
  }
};

/// \brief A frozen Linear of the model and the adapter riding on it (none, LoRA, dual, experts).
/// The Linear stays where the model keeps it; this object points its `adapter` hook here.
template <class S>
class AdaptedLinear {
 public:
  AdaptedLinear(Linear<S>& base, std::string name, AdapterKind kind,
                std::unique_ptr<LinearAdapter<S>> adapter)
      : base_(&base), name_(std::move(name)), kind_(kind), adapter_(std::move(adapter)) {
    base_->trainable = false;  // W0 is frozen whatever the adapter kind
    base_->adapter = adapter_.get();
  }
  AdaptedLinear(const AdaptedLinear&) = delete;
  AdaptedLinear& operator=(const AdaptedLinear&) = delete;
  ~AdaptedLinear() {
    if (base_->adapter == adapter_.get()) base_->adapter = nullptr;
  }

  const std::string& name() const { return name_; }
  AdapterKind kind() const { return kind_; }
  Linear<S>& base() { return *base_; }
  const Linear<S>& base() const { return *base_; }
  /// \brief The adapter, or nullptr for a layer without one.
  const LinearAdapter<S>* adapter_or_null() const { return adapter_.get(); }
  /// \brief The adapter (throws for a layer without one).
  LinearAdapter<S>& adapter() {
    LVLA_CHECK(adapter_ != nullptr, "AdaptedLinear::adapter(", name_, "): this layer has no adapter");
    return *adapter_;
  }
  /// \brief The adapter as its concrete type, or nullptr when it is another kind.
  LoraAdapter<S>* lora() { return dynamic_cast<LoraAdapter<S>*>(adapter_.get()); }
  DualLoraAdapter<S>* dual() { return dynamic_cast<DualLoraAdapter<S>*>(adapter_.get()); }
  ExpertLoraAdapter<S>* experts() { return dynamic_cast<ExpertLoraAdapter<S>*>(adapter_.get()); }

  /// \brief Folds a single LoRA into W0 for deployment (throws for other kinds: a gated or routed
  /// update depends on the sample and has no single merged weight).
  void merge() { single("merge")->merge(base_->w); }
  /// \brief Restores W0 exactly.
  void unmerge() { single("unmerge")->unmerge(base_->w); }
  bool merged() { return kind_ == AdapterKind::Lora && lora()->merged(); }

 private:
  LoraAdapter<S>* single(const char* what) {
    LVLA_CHECK(kind_ == AdapterKind::Lora, "AdaptedLinear::", what, "(", name_,
               "): only a single LoRA can be merged, this layer has '", adapter_kind_name(kind_), "'");
    return lora();
  }

  Linear<S>* base_;
  std::string name_;
  AdapterKind kind_;
  std::unique_ptr<LinearAdapter<S>> adapter_;
};

/// \brief Trainable scalars per adapter group (the paper's Table 3 column).
struct AdapterParamCounts {
  Index lora = 0;        ///< single LoRA
  Index short_term = 0;  ///< dual: short-term pathways
  Index long_term = 0;   ///< dual: long-term pathways
  Index gate = 0;        ///< dual: the shared gate
  Index experts = 0;     ///< experts: every allocated expert, the shared adapters and the router
  Index experts_trainable = 0;  ///< experts: what is not frozen now (newest expert, shared, router)
  Index custom = 0;      ///< a custom kind: all of its groups
  Index total() const { return lora + short_term + long_term + gate + experts + custom; }
};

/// \brief The per-batch state of an AdapterSet: what its gate (dual) or router (experts) computed
/// for the batch and the gradients the layers collect for it. One per workspace (per thread);
/// empty and unused for kinds without one.
template <class S>
struct AdapterSetCache {
  GateCache<S> gate;
  RouterCache<S> router;
  /// Evaluation only: when finite (in [0, 1]), every sample's alpha of every layer is this value
  /// instead of the gate's (1: long-term pathway only, 0: short-term only), e.g. to ask what each
  /// pathway holds or to give the newest task the short-term pathway (an oracle gate). NaN (the
  /// default): the gate decides. A backward through a forward with an override throws.
  double gate_override = std::numeric_limits<double>::quiet_NaN();
  /// Per-sample alpha fixed by the caller, for training or evaluation: when not empty, it holds
  /// one value in [0, 1] per sample of the batch, and every layer of sample i mixes the pathways
  /// by alpha_rows[i] instead of the gate's alpha (e.g. 0 on current samples and 1 on replayed
  /// ones: the pathways in fixed roles). The gate learns nothing from such a batch: backward_end
  /// discards dL/dalpha. Empty (the default): the gate decides.
  std::vector<double> alpha_rows;
};

/// \brief The adapters of one model, all of the kind config.kind.
///
/// Use: attach() every Linear to adapt (module-path names), register_params(store), finalize the
/// store, init(rng). Per batch: forward_begin(ctx, cache) (runs the gate or router on
/// ctx.context into `cache` and points ctx.batch at it), the model's forward and backward with
/// that ctx (the Linears call their adapters), backward_end(cache). The set itself keeps no
/// per-batch state: a model can serve several workspaces, each with its own cache.
template <class S>
class AdapterSet {
 public:
  explicit AdapterSet(const AdapterConfig& cfg) : cfg_(cfg) {
    LVLA_CHECK(cfg.kind != AdapterKind::Custom, "AdapterSet: kind 'custom' needs its CustomAdapterKind: ",
               "construct with AdapterSet(cfg, kind)");
    cfg_.validate("AdapterSet");
  }
  /// \brief A set of a user's own adapter kind (cfg.kind must be Custom; cfg.rates and cfg.lora
  /// are unused, the kind declares its groups).
  AdapterSet(const AdapterConfig& cfg, CustomAdapterKind<S> kind) : cfg_(cfg), custom_(std::move(kind)) {
    LVLA_CHECK(cfg.kind == AdapterKind::Custom, "AdapterSet: a CustomAdapterKind needs cfg.kind = Custom, got '",
               adapter_kind_name(cfg.kind), "'");
    LVLA_CHECK(!custom_.name.empty(), "AdapterSet: the custom adapter kind needs a name");
    LVLA_CHECK(static_cast<bool>(custom_.make) && static_cast<bool>(custom_.init), "AdapterSet: custom adapter kind '",
               custom_.name, "' needs both make and init");
    LVLA_CHECK(!custom_.groups.empty(), "AdapterSet: custom adapter kind '", custom_.name,
               "' declares no parameter group");
    for (const auto& g : custom_.groups)
      for (const char* builtin : {AdapterGroups::lora, AdapterGroups::short_term, AdapterGroups::long_term,
                                  AdapterGroups::gate, AdapterGroups::experts})
        LVLA_CHECK(g.first != builtin && g.first.rfind(AdapterGroups::expert_prefix, 0) != 0,
                   "AdapterSet: custom adapter kind '", custom_.name, "' uses the built-in group name '", g.first,
                   "'; give its groups names of their own");
  }
  AdapterSet(const AdapterSet&) = delete;
  AdapterSet& operator=(const AdapterSet&) = delete;

  /// \brief Marks `base` (a layer with `in` inputs and `out` outputs) for adaptation under module
  /// path `name`, before register_params. The shape is given because the base's weight view is
  /// bound only when its own store is finalized, which may be the same store as the adapters'
  /// (it is checked against the bound weight when there is one). The Linear must stay at its
  /// address while this set lives.
  void attach(Linear<S>& base, const std::string& name, Index in, Index out) {
    LVLA_CHECK(!registered_, "AdapterSet::attach(", name, "): attach before register_params");
    LVLA_CHECK(!name.empty(), "AdapterSet::attach: name must not be empty");
    LVLA_CHECK(in > 0 && out > 0, "AdapterSet::attach(", name, "): in and out must be > 0, got in=",
               in, " out=", out);
    if (base.w.weight.data() != nullptr)
      LVLA_CHECK(base.in() == in && base.out() == out, "AdapterSet::attach(", name,
                 "): the Linear is (out, in) = (", base.out(), ", ", base.in(), "), got (", out,
                 ", ", in, ")");
    for (const Pending& p : pending_)
      LVLA_CHECK(p.name != name && p.base != &base, "AdapterSet::attach(", name,
                 "): this name or Linear is attached twice");
    if (cfg_.kind != AdapterKind::None && cfg_.kind != AdapterKind::Custom)  // a custom kind has no LoRA rank
      cfg_.lora.validate(("AdapterSet::attach(" + name + ")").c_str(), in, out);
    pending_.push_back(Pending{&base, name, in, out});
  }
  /// \brief attach() for a Linear whose weight view is already bound (its shape is read from it).
  void attach(Linear<S>& base, const std::string& name) {
    LVLA_CHECK(base.w.weight.data() != nullptr, "AdapterSet::attach(", name,
               "): the Linear is not bound yet; pass its in and out");
    attach(base, name, base.in(), base.out());
  }

  /// \brief Creates the adapters and registers their groups and tensors in `store`.
  void register_params(ParamStore<S>& store) {
    LVLA_CHECK(!registered_, "AdapterSet::register_params: called twice");
    registered_ = true;
    const Index n = static_cast<Index>(pending_.size());
    const AdapterRates& r = cfg_.rates;
    const double wd = r.weight_decay;
    if (cfg_.kind == AdapterKind::Lora) store.add_group(AdapterGroups::lora, {r.lora, wd, false});
    if (cfg_.kind == AdapterKind::DualLora && n > 0) {
      store.add_group(AdapterGroups::short_term, {r.short_term, wd, false});
      store.add_group(AdapterGroups::long_term, {r.long_term, wd, false});
      store.add_group(AdapterGroups::gate, {r.gate, wd, false});
      gate_ = std::make_unique<GateBank<S>>(
          GateConfig{cfg_.context_dim, cfg_.gate_projection_dim, n, cfg_.initial_alpha});
      gate_->register_params(store, AdapterGroups::gate);
    }
    if (cfg_.kind == AdapterKind::Custom && n > 0)
      for (const auto& g : custom_.groups) store.add_group(g.first, g.second);
    if (cfg_.kind == AdapterKind::Experts && n > 0) {
      store.add_group(AdapterGroups::experts, {r.experts, wd, false});
      for (Index e = 0; e < cfg_.max_experts; ++e)
        store.add_group(expert_group(e), {r.experts, wd, e != 0});  // expert 0 starts active
      router_ = std::make_unique<ExpertRouter<S>>(RouterConfig{cfg_.context_dim, cfg_.max_experts});
      router_->register_params(store, AdapterGroups::experts);
    }
    for (Index i = 0; i < n; ++i) {
      const Pending& pend = pending_[static_cast<std::size_t>(i)];
      Linear<S>& base = *pend.base;
      const std::string& name = pend.name;
      std::unique_ptr<LinearAdapter<S>> ad;
      switch (cfg_.kind) {
        case AdapterKind::None:
          break;
        case AdapterKind::Lora: {
          auto a = std::make_unique<LoraAdapter<S>>(pend.in, pend.out, cfg_.lora);
          a->register_params(store, AdapterGroups::lora, name);
          ad = std::move(a);
          break;
        }
        case AdapterKind::DualLora: {
          auto a = std::make_unique<DualLoraAdapter<S>>(pend.in, pend.out, cfg_.lora, n, i);
          a->register_params(store, AdapterGroups::short_term, AdapterGroups::long_term, name);
          ad = std::move(a);
          break;
        }
        case AdapterKind::Experts: {
          auto a = std::make_unique<ExpertLoraAdapter<S>>(pend.in, pend.out, cfg_.lora, router_.get());
          a->register_params(store, AdapterGroups::experts, AdapterGroups::expert_prefix, name);
          ad = std::move(a);
          break;
        }
        case AdapterKind::Custom:
          ad = custom_.make(pend.in, pend.out, name, store);
          LVLA_CHECK(ad != nullptr, "AdapterSet::register_params: custom adapter kind '", custom_.name,
                     "' made no adapter for '", name, "'");
          break;
      }
      layers_.push_back(std::make_unique<AdaptedLinear<S>>(base, name, cfg_.kind, std::move(ad)));
    }
    pending_.clear();
  }

  /// \brief Initialises every adapter (PEFT), the gate (initial alpha) and the router (uniform).
  void init(Rng& rng) {
    LVLA_CHECK(registered_, "AdapterSet::init: register_params and finalize the store first");
    for (auto& l : layers_) {
      if (LoraAdapter<S>* a = l->lora()) a->init(rng);
      if (DualLoraAdapter<S>* a = l->dual()) a->init(rng);
      if (ExpertLoraAdapter<S>* a = l->experts()) a->init(rng);
      if (cfg_.kind == AdapterKind::Custom) custom_.init(l->adapter(), rng);
    }
    if (gate_) gate_->init(rng);
    if (router_) router_->init();
  }

  /// \brief Runs the gate (dual) or router (experts) on ctx.context (B, Dc) for this batch into
  /// `cache` and sets ctx.batch to its values (nullptr for kinds without per-batch values).
  void forward_begin(AdapterContext<S>& ctx, AdapterSetCache<S>& cache) const {
    ctx.batch = nullptr;
    LVLA_CHECK(gate_ || (std::isnan(cache.gate_override) && cache.alpha_rows.empty()),
               "AdapterSet::forward_begin: gate_override and alpha_rows set a dual LoRA's gate; the adapters are '",
               adapter_kind_name(cfg_.kind), "', which have none (clear them, or the run would silently ignore them)");
    if (!gate_ && !router_) return;
    LVLA_CHECK(ctx.context != nullptr, "AdapterSet::forward_begin: '",
               adapter_kind_name(cfg_.kind), "' adapters need the per-sample context (B, ",
               cfg_.context_dim, ")");
    if (gate_) {
      gate_->forward(*ctx.context, cache.gate);
      if (!std::isnan(cache.gate_override)) {
        LVLA_CHECK(cache.gate_override >= 0.0 && cache.gate_override <= 1.0, "AdapterSet::forward_begin: "
                   "gate_override must be in [0, 1] (or NaN: the gate's own alpha), got ", cache.gate_override);
        LVLA_CHECK(cache.alpha_rows.empty(), "AdapterSet::forward_begin: both gate_override and alpha_rows are set; "
                   "set one of them");
        cache.gate.out.values.setConstant(static_cast<S>(cache.gate_override));
      }
      if (!cache.alpha_rows.empty()) {
        const Index b = cache.gate.out.values.rows();
        LVLA_CHECK(static_cast<Index>(cache.alpha_rows.size()) == b, "AdapterSet::forward_begin: alpha_rows holds ",
                   cache.alpha_rows.size(), " values for a batch of ", b, " samples (one per sample, or none)");
        for (Index i = 0; i < b; ++i) {
          const double v = cache.alpha_rows[static_cast<std::size_t>(i)];
          LVLA_CHECK(v >= 0.0 && v <= 1.0, "AdapterSet::forward_begin: alpha_rows[", i, "] must be in [0, 1], got ", v);
          cache.gate.out.values.row(i).setConstant(static_cast<S>(v));
        }
      }
      ctx.batch = &cache.gate.out;
    }
    if (router_) {
      router_->forward(*ctx.context, cache.router);
      ctx.batch = &cache.router.out;
    }
  }
  /// \brief Backpropagates the dL/dalpha (dL/dpi) the layers collected in `cache` into the gate
  /// (router). Required after every backward of a dual-LoRA or experts model: the next
  /// forward_begin on this cache throws if a backward's dL/dalpha was never backpropagated (the
  /// gate would silently not learn).
  void backward_end(AdapterSetCache<S>& cache) {
    LVLA_CHECK(!gate_ || std::isnan(cache.gate_override), "AdapterSet::backward_end: the forward ran with "
               "gate_override set (an evaluation setting): alpha was not the gate's, so there is no gradient to give "
               "it; set gate_override to NaN before training");
    if (gate_ && !cache.alpha_rows.empty()) cache.gate.out.pending = false;  // alpha was the caller's: no gradient
    else if (gate_) gate_->backward(cache.gate);
    if (router_) router_->backward(cache.router);
  }

  /// \brief Freezes the current expert and makes the next one the trainable one (a new task).
  void activate_next_expert(ParamStore<S>& store) {
    LVLA_CHECK(router_ != nullptr, "AdapterSet::activate_next_expert: the adapters are '",
               adapter_kind_name(cfg_.kind), "', not experts");
    const Index old = router_->active() - 1;
    router_->activate_next();
    ParamGroupOptions o = store.group(expert_group(old)).options;
    o.frozen = true;
    store.add_group(expert_group(old), o);
    o.frozen = false;
    store.add_group(expert_group(old + 1), o);
  }

  /// \brief Trainable scalars per group, from the store the set registered in.
  AdapterParamCounts param_counts(const ParamStore<S>& store) const {
    AdapterParamCounts c;
    auto count = [&](const char* g) { return store.has_group(g) ? store.count(g) : Index(0); };
    c.lora = count(AdapterGroups::lora);
    c.short_term = count(AdapterGroups::short_term);
    c.long_term = count(AdapterGroups::long_term);
    c.gate = count(AdapterGroups::gate);
    if (store.has_group(AdapterGroups::experts)) {
      c.experts = c.experts_trainable = store.count(AdapterGroups::experts);
      for (Index e = 0; e < cfg_.max_experts; ++e) {
        const auto& g = store.group(expert_group(e));
        c.experts += g.size();
        if (!g.options.frozen) c.experts_trainable += g.size();
      }
    }
    if (cfg_.kind == AdapterKind::Custom)
      for (const auto& g : custom_.groups) c.custom += store.has_group(g.first) ? store.count(g.first) : Index(0);
    return c;
  }

  /// \brief The groups this set registered (what adapter files hold).
  std::vector<std::string> groups() const {
    std::vector<std::string> g;
    if (layers_.empty()) return g;
    switch (cfg_.kind) {
      case AdapterKind::None: break;
      case AdapterKind::Lora: g = {AdapterGroups::lora}; break;
      case AdapterKind::DualLora:
        g = {AdapterGroups::short_term, AdapterGroups::long_term, AdapterGroups::gate};
        break;
      case AdapterKind::Experts:
        g = {AdapterGroups::experts};
        for (Index e = 0; e < cfg_.max_experts; ++e) g.push_back(expert_group(e));
        break;
      case AdapterKind::Custom:
        for (const auto& grp : custom_.groups) g.push_back(grp.first);
        break;
    }
    return g;
  }

  /// \brief Merges every single-LoRA layer into its W0 / restores every W0 exactly.
  /// \brief The merged weights of a batch (ctx as forward_begin left it) of every layer whose
  /// module name starts with one of `prefixes` and whose kind has a merged form (single and dual
  /// LoRA; experts run unmerged), into `out` (its matrices are reused). A forward with
  /// ctx.merged = &out then skips those adapters' low-rank passes (forward only: no cache for
  /// backward is kept).
  void merge_weights(const AdapterContext<S>& ctx, const std::vector<std::string>& prefixes, MergedWeights<S>& out,
                     GemmWorkspace<S>& ws) const {
    std::size_t n = 0;
    for (const auto& l : layers_) {
      const LinearAdapter<S>* a = l->adapter_or_null();
      if (!a) continue;
      bool wanted = false;
      for (const std::string& p : prefixes) wanted = wanted || l->name().rfind(p, 0) == 0;
      if (!wanted) continue;
      if (out.entries.size() <= n) out.entries.emplace_back();
      auto& e = out.entries[n];
      if (!a->merged_weights(l->base().w.weight, ctx, e.second, ws)) continue;
      e.first = a;
      ++n;
    }
    out.entries.resize(n);
  }

  void merge_all() {
    for (auto& l : layers_) l->merge();
  }
  void unmerge_all() {
    for (auto& l : layers_) l->unmerge();
  }

  const AdapterConfig& config() const { return cfg_; }
  AdapterKind kind() const { return cfg_.kind; }
  /// \brief adapter_kind_name(kind()), or the custom kind's own name.
  std::string kind_name() const { return cfg_.kind == AdapterKind::Custom ? custom_.name : adapter_kind_name(cfg_.kind); }
  Index size() const { return static_cast<Index>(layers_.size()); }
  AdaptedLinear<S>& layer(Index i) {
    LVLA_CHECK(i >= 0 && i < size(), "AdapterSet::layer: index ", i, " is outside [0, ", size(), ")");
    return *layers_[static_cast<std::size_t>(i)];
  }
  /// \brief The layer attached under `name`; throws when there is none.
  AdaptedLinear<S>& layer(const std::string& name) {
    for (auto& l : layers_)
      if (l->name() == name) return *l;
    throw Error(detail::cat("AdapterSet::layer: no adapted layer named '", name, "'"));
  }
  GateBank<S>* gate() { return gate_.get(); }
  const GateBank<S>* gate() const { return gate_.get(); }
  ExpertRouter<S>* router() { return router_.get(); }
  const ExpertRouter<S>* router() const { return router_.get(); }
  static std::string expert_group(Index e) { return AdapterGroups::expert_prefix + std::to_string(e); }

 private:
  struct Pending {
    Linear<S>* base;
    std::string name;
    Index in, out;
  };
  AdapterConfig cfg_;
  std::vector<Pending> pending_;
  std::vector<std::unique_ptr<AdaptedLinear<S>>> layers_;
  std::unique_ptr<GateBank<S>> gate_;
  std::unique_ptr<ExpertRouter<S>> router_;
  CustomAdapterKind<S> custom_;  // kind Custom only
  bool registered_ = false;
};

}  // namespace lvla
