// lvla.Policy (a checkpoint's policy: action chunks from NumPy observations, its normalisers and
// metadata), lvla.Normalizer, lvla.lifelong (methods, presets, metrics and the lifelong stream of
// apps/lvla_lifelong without its files) and lvla._timing (the C++ loops scripts/bench.sh sets the
// Python calls against). docs/python.md describes the API.
#include "bindings.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <map>
#include <set>

#include "pipeline.hpp"  // apps/: the demonstrations, environment options and presets of the stream

namespace lvla_python {

using namespace lvla;

namespace {

// ---- lvla.Normalizer ----------------------------------------------------------------------------

py::dict normalizer_dict(const Normalizer& n) { return json_to_python(n.to_json()).cast<py::dict>(); }

Normalizer normalizer_from_dict(const py::handle& d, const char* who) {
  LVLA_CHECK(py::isinstance<py::dict>(d), who, ": expected a dict {'kind', 'offset', 'scale'}");
  const std::string text = py::module_::import("json").attr("dumps")(d).cast<std::string>();
  try {
    return Normalizer::from_json(nlohmann::json::parse(text));
  } catch (const nlohmann::json::exception& e) {
    throw Error(detail::cat(who, ": ", e.what()));
  }
}

template <class T>
py::array normalizer_apply(const Normalizer& n, const py::handle& x, bool inverse, const char* who) {
  py::array a = py::reinterpret_borrow<py::array>(x);
  const bool vec = a.ndim() == 1;
  const auto in = input_array<T>(x, who, vec ? std::vector<py::ssize_t>{n.dim()} : std::vector<py::ssize_t>{-1, n.dim()},
                                 false);
  const Index rows = vec ? 1 : in.shape(0);
  Mat<T> m = Eigen::Map<const Mat<T>>(in.data(), rows, n.dim());
  if (inverse) n.unnormalize(m);
  else n.normalize(m);
  if (vec) return owned_array(std::move(m), {static_cast<py::ssize_t>(n.dim())});
  return owned_array(std::move(m));
}

py::array normalizer_call(const Normalizer& n, const py::handle& x, bool inverse) {
  const char* who = inverse ? "Normalizer.unnormalize: x" : "Normalizer.normalize: x";
  LVLA_CHECK(py::isinstance<py::array>(x), who, ": expected a float32 or float64 NumPy array of shape (D,) or (N, D)");
  const py::array a = py::reinterpret_borrow<py::array>(x);
  if (a.dtype().is(py::dtype::of<float>())) return normalizer_apply<float>(n, x, inverse, who);
  return normalizer_apply<double>(n, x, inverse, who);
}

void bind_normalizer(py::module_& m) {
  py::class_<Normalizer>(m, "Normalizer", R"doc(
A state or action normaliser as a policy stores it: x_n = (x - offset) / scale per feature
(z-score: offset the mean, scale the standard deviation; quantile: [q01, q99] to [-1, 1]; none:
the identity). normalize / unnormalize take float32 or float64 arrays (D,) or (N, D) and return
new arrays of the same dtype.)doc")
      .def(py::init<Index>(), py::arg("dim"), "The identity normaliser of `dim` features.")
      .def_static(
          "fit",
          [](const std::string& kind, const py::handle& data) {
            const auto a = input_array<double>(data, "Normalizer.fit: data", {-1, -1}, false);
            const Mat<double> m = Eigen::Map<const Mat<double>>(a.data(), a.shape(0), a.shape(1));
            return Normalizer::fit<double>(normalization_from_name(kind), m);
          },
          py::arg("kind"), py::arg("data"),
          "Fits 'zscore', 'quantile' or 'none' statistics to the rows of data (N, D) float64.")
      .def_static("from_dict", [](const py::dict& d) { return normalizer_from_dict(d, "Normalizer.from_dict"); },
                  py::arg("d"), "From to_dict()'s output (as checkpoints store it); bad values raise lvla.Error.")
      .def("to_dict", &normalizer_dict, "{'kind', 'offset', 'scale'}, as checkpoints store it.")
      .def_property_readonly("kind", [](const Normalizer& n) { return std::string(normalization_name(n.kind())); },
                             "'none', 'zscore' or 'quantile'.")
      .def_property_readonly("dim", &Normalizer::dim, "Number of features.")
      .def_property_readonly(
          "offset", [](const Normalizer& n) { return py::array(normalizer_dict(n)["offset"]); }, "Per-feature offsets (D,).")
      .def_property_readonly(
          "scale", [](const Normalizer& n) { return py::array(normalizer_dict(n)["scale"]); }, "Per-feature scales (D,).")
      .def("normalize", [](const Normalizer& n, const py::handle& x) { return normalizer_call(n, x, false); },
           py::arg("x"), "(x - offset) / scale, a new array.")
      .def("unnormalize", [](const Normalizer& n, const py::handle& x) { return normalizer_call(n, x, true); },
           py::arg("x"), "x * scale + offset, a new array.")
      .def("__repr__", [](const Normalizer& n) {
        return detail::cat("lvla.Normalizer(kind='", normalization_name(n.kind()), "', dim=", n.dim(), ")");
      });
}

// ---- lvla.Policy ----------------------------------------------------------------------------------

struct PyPolicy {
  std::unique_ptr<VlaPolicy<float>> policy;
  PolicyWorkspace<float> ws;
  Metadata metadata;
  std::string path;
  Rng rng{0};  // the sampler of calls without rng=
  CallLock lock;
  std::string last_text;  // the instruction of the cached tokens
  TextTokens tokens;
  bool has_tokens = false;

  const TextTokens& encode(const std::string& text) {
    if (!has_tokens || text != last_text) {
      tokens = policy->encode_text(text);
      last_text = text;
      has_tokens = true;
    }
    return tokens;
  }
};

std::unique_ptr<PyPolicy> load_policy(const std::string& path, const std::string& adapter, Index rank, std::uint64_t seed,
                                      bool backbone_only) {
  auto p = std::make_unique<PyPolicy>();
  py::gil_scoped_release nogil;
  p->path = path;
  const SafetensorsContents f = safetensors_load(path);  // read once; missing or corrupt files throw here, naming it
  p->metadata = f.metadata;
  auto header = VlaPolicy<float>::read_checkpoint_header(f, path);
  PolicyConfig pc = header.first;
  if (backbone_only) {
    pc.adapter.kind = adapter_kind_from_name(adapter);
    LVLA_CHECK(pc.adapter.kind != AdapterKind::Custom, "Policy.from_backbone: adapter must be none, lora, dual_lora or experts");
    if (rank > 0) {
      pc.adapter.lora.alpha *= static_cast<double>(rank) / static_cast<double>(pc.adapter.lora.rank);
      pc.adapter.lora.rank = rank;
    }
  }
  p->policy = std::make_unique<VlaPolicy<float>>(pc, header.second, seed);
  p->policy->load(f, path, backbone_only);
  p->rng = Rng(seed);
  return p;
}

// The (cameras * S * S * 3) bytes of one observation's images: (S, S, 3) for one camera or
// (C, S, S, 3); read in place.
py::array_t<std::uint8_t> images_argument(const PyPolicy& p, const py::handle& images, const char* who) {
  const PolicyConfig& c = p.policy->config();
  const py::ssize_t s = c.image_size, cams = c.cameras;
  if (py::isinstance<py::array>(images) && py::reinterpret_borrow<py::array>(images).ndim() == 3 && cams == 1)
    return input_array<std::uint8_t>(images, who, {s, s, 3}, false);
  return input_array<std::uint8_t>(images, who, {cams, s, s, 3}, false);
}

Vec<float> state_argument(const PyPolicy& p, const py::handle& state, const char* who) {
  const auto a = input_array<float>(state, who, {p.policy->config().state_dim});
  return Eigen::Map<const Vec<float>>(a.data(), a.shape(0));
}

py::array_t<float> policy_act(PyPolicy& p, const py::handle& images, const std::string& instruction,
                              const py::handle& state, const py::object& rng) {
  const auto img = images_argument(p, images, "Policy.act: images");
  const Vec<float> st = state_argument(p, state, "Policy.act: state");
  Rng local;
  Rng* r = rng.is_none() ? &p.rng : rng_argument(rng, local, "Policy.act");
  Mat<float> chunk;
  {
    py::gil_scoped_release nogil;
    std::lock_guard<std::mutex> g(p.lock.mutex);
    chunk = p.policy->act(img.data(), p.encode(instruction), st, *r, p.ws);
  }
  return owned_array(std::move(chunk));
}

py::array_t<float> policy_act_batch(PyPolicy& p, const py::handle& images, const py::object& instructions,
                                    const py::handle& states, const py::object& rngs) {
  const PolicyConfig& c = p.policy->config();
  const py::ssize_t s = c.image_size, cams = c.cameras;
  py::array_t<std::uint8_t> img;
  if (py::isinstance<py::array>(images) && py::reinterpret_borrow<py::array>(images).ndim() == 4 && cams == 1)
    img = input_array<std::uint8_t>(images, "Policy.act_batch: images", {-1, s, s, 3}, false);
  else
    img = input_array<std::uint8_t>(images, "Policy.act_batch: images", {-1, cams, s, s, 3}, false);
  const py::ssize_t b = img.shape(0);
  LVLA_CHECK(b > 0, "Policy.act_batch: no observations (images has 0 rows)");
  const auto st = input_array<float>(states, "Policy.act_batch: states", {b, c.state_dim});
  std::vector<std::string> texts;
  if (py::isinstance<py::str>(instructions)) {
    texts.assign(static_cast<std::size_t>(b), instructions.cast<std::string>());
  } else {
    LVLA_CHECK(py::isinstance<py::list>(instructions) || py::isinstance<py::tuple>(instructions),
               "Policy.act_batch: instructions must be a str or a list of ", b, " str");
    texts = instructions.cast<std::vector<std::string>>();
    LVLA_CHECK(static_cast<py::ssize_t>(texts.size()) == b, "Policy.act_batch: ", texts.size(), " instructions for ", b,
               " observations");
  }
  std::vector<Rng> locals;
  std::vector<Rng*> gens;
  if (rngs.is_none()) {
    gens.assign(static_cast<std::size_t>(b), &p.rng);
  } else if (py::isinstance<py::list>(rngs) || py::isinstance<py::tuple>(rngs)) {
    LVLA_CHECK(static_cast<py::ssize_t>(py::len(rngs)) == b, "Policy.act_batch: ", py::len(rngs), " generators for ", b,
               " observations (one each)");
    locals.resize(static_cast<std::size_t>(b));
    for (py::ssize_t i = 0; i < b; ++i)
      gens.push_back(rng_argument(rngs[py::int_(i)], locals[static_cast<std::size_t>(i)], "Policy.act_batch"));
  } else {
    locals.resize(1);
    gens.assign(static_cast<std::size_t>(b), rng_argument(rngs, locals[0], "Policy.act_batch"));
  }
  const Index h = c.horizon, a = c.action_dim;
  py::array_t<float> out({b, static_cast<py::ssize_t>(h), static_cast<py::ssize_t>(a)});
  float* dst = out.mutable_data();
  {
    py::gil_scoped_release nogil;
    std::lock_guard<std::mutex> g(p.lock.mutex);
    std::vector<PolicySample<float>> obs(static_cast<std::size_t>(b));
    const std::size_t bytes = static_cast<std::size_t>(cams * s * s * 3);
    for (py::ssize_t i = 0; i < b; ++i) {
      PolicySample<float>& o = obs[static_cast<std::size_t>(i)];
      o.images = img.data() + static_cast<std::size_t>(i) * bytes;
      o.text = p.policy->encode_text(texts[static_cast<std::size_t>(i)]);
      o.state = Eigen::Map<const Vec<float>>(st.data() + i * c.state_dim, c.state_dim);
    }
    const std::vector<Mat<float>> chunks = p.policy->act_batch(obs, gens, p.ws);
    for (py::ssize_t i = 0; i < b; ++i)
      std::copy(chunks[static_cast<std::size_t>(i)].data(), chunks[static_cast<std::size_t>(i)].data() + h * a,
                dst + i * h * a);
  }
  return out;
}

void bind_policy_class(py::module_& m) {
  py::class_<PyPolicy>(m, "Policy", R"doc(
The pi0-style policy of an lvla checkpoint: the shipped backbones (data/*.safetensors) and any saved
policy (e.g. a stream's final_policy.safetensors).

    policy = lvla.Policy("data/backbone.safetensors")
    chunk = policy.act(obs["agentview_rgb"], env.instruction, obs["state"])   # (H, A) float32

Inputs are read in place (no copy): images uint8 (S, S, 3) for one camera or (C, S, S, 3), state
float32 (state_dim,), both C-contiguous; a wrong dtype, shape or layout raises lvla.Error. The
chunk comes back as a NumPy view of the library's own buffer (no copy), unnormalised, its rows the
next H actions. The GIL is released while the policy runs; one call at a time per Policy.
)doc")
      .def(py::init([](const std::string& path, std::uint64_t seed) { return load_policy(path, "none", 0, seed, false); }),
           py::arg("path"), py::kw_only(), py::arg("seed") = 0,
           "Loads the whole checkpoint at `path` (config, vocabulary, normalisers, weights, adapters). `seed` seeds "
           "the sampler of calls without rng=. A missing or corrupt file raises lvla.Error.")
      .def_static(
          "from_backbone",
          [](const std::string& path, const std::string& adapter, Index rank, std::uint64_t seed) {
            return load_policy(path, adapter, rank, seed, true);
          },
          py::arg("path"), py::kw_only(), py::arg("adapter") = "lora", py::arg("rank") = 0, py::arg("seed") = 0,
          "A policy with the frozen backbone of the checkpoint at `path` and fresh adapters of kind `adapter` ('none', "
          "'lora', 'dual_lora', 'experts'; rank 0 keeps the config's, PEFT-initialised from Rng(seed): a no-op until "
          "trained or loaded), as a lifelong stream starts.")
      .def("act", &policy_act, py::arg("images"), py::arg("instruction"), py::arg("state"), py::kw_only(),
           py::arg("rng") = py::none(),
           R"doc(One action chunk (H, A) float32 for one observation.

rng: an lvla.Rng (advanced, so a sampler continues across calls), an int seed (a fresh Rng(seed):
the same inputs and seed give the same chunk bit for bit, as the C++ VlaPolicy::act does), or
None (the policy's own sampler, seeded at construction).)doc")
      .def("act_batch", &policy_act_batch, py::arg("images"), py::arg("instructions"), py::arg("states"), py::kw_only(),
           py::arg("rngs") = py::none(),
           R"doc(B chunks (B, H, A) float32 in one batched pass.

images (B, S, S, 3) (one camera) or (B, C, S, S, 3) uint8, states (B, state_dim) float32, instructions a
list of B str (or one str for all), rngs a list of B lvla.Rng / int seeds (one sampler each: chunk i
then equals act() of observation i with rngs[i], bit for bit), or one Rng / seed / None shared by all
(they draw in turn). The chunks are copied into the one (B, H, A) array.)doc")
      .def(
          "encode_text",
          [](PyPolicy& p, const std::string& text) {
            const TextTokens t = p.policy->encode_text(text);
            py::dict d;
            d["ids"] = t.ids;
            d["valid"] = std::vector<int>(t.valid.begin(), t.valid.end());
            return d;
          },
          py::arg("instruction"), "The instruction's token ids and validity (max_text_tokens each), as the policy reads it.")
      .def(
          "save",
          [](PyPolicy& p, const std::string& path, const std::map<std::string, std::string>& extra) {
            py::gil_scoped_release nogil;
            std::lock_guard<std::mutex> g(p.lock.mutex);
            p.policy->save(path, extra);
          },
          py::arg("path"), py::arg("metadata") = std::map<std::string, std::string>{},
          "Saves the whole policy to one safetensors checkpoint (atomically), with extra metadata strings.")
      .def(
          "save_adapters",
          [](PyPolicy& p, const std::string& path) {
            py::gil_scoped_release nogil;
            std::lock_guard<std::mutex> g(p.lock.mutex);
            AdapterSet<float>* set = p.policy->adapters();
            LVLA_CHECK(set != nullptr, "Policy.save_adapters: this policy has no adapters (adapter kind 'none'); use "
                       "Policy.from_backbone(path, adapter='lora')");
            save_adapters(path, *set, p.policy->params());
          },
          py::arg("path"),
          "Writes the adapters alone (PEFT's `<module>.lora_A.weight` / `.lora_B.weight` names for a LoRA), atomically.")
      .def(
          "load_adapters",
          [](PyPolicy& p, const std::string& path) {
            py::gil_scoped_release nogil;
            std::lock_guard<std::mutex> g(p.lock.mutex);
            AdapterSet<float>* set = p.policy->adapters();
            LVLA_CHECK(set != nullptr, "Policy.load_adapters: this policy has no adapters (adapter kind 'none')");
            load_adapters(path, *set, p.policy->params());
          },
          py::arg("path"),
          "Loads an adapter file into this policy's adapters; a file of another shape, rank or kind raises lvla.Error "
          "and changes nothing.")
      .def(
          "adapter_tensors",
          [](py::object self) {
            PyPolicy& p = self.cast<PyPolicy&>();
            AdapterSet<float>* set = p.policy->adapters();
            py::dict d;
            if (!set) return d;
            ParamStore<float>& store = p.policy->params();
            for (const std::string& g : set->groups()) {
              const std::size_t gid = store.group_id(g);
              for (const ParamTensorInfo& t : store.tensors()) {
                if (t.group != gid) continue;
                MatMap<float> v = store.value(t.name);
                d[py::str(t.name)] = t.is_vector ? view_array<float>(v.data(), {static_cast<py::ssize_t>(t.size())}, self)
                                                 : view_array<float>(v.data(), {static_cast<py::ssize_t>(t.rows),
                                                                                static_cast<py::ssize_t>(t.cols)}, self);
              }
            }
            return d;
          },
          "Writable views {name: array} of the adapter tensors (no copies); empty without adapters.")
      .def_property_readonly("config", [](const PyPolicy& p) { return json_to_python(p.policy->config().to_json()); },
                             "The PolicyConfig as a dict (sizes, scheduler, normalisation, adapters).")
      .def_property_readonly(
          "metadata",
          [](const PyPolicy& p) {
            py::dict d;
            for (const auto& kv : p.metadata) d[py::str(kv.first)] = kv.second;
            return d;
          },
          "The checkpoint's metadata strings as loaded (lvla.config, lvla.vocab, lvla.normalizers, provenance, ...).")
      .def_property_readonly("path", [](const PyPolicy& p) { return p.path; }, "The checkpoint it was loaded from.")
      .def_property_readonly("image_size", [](const PyPolicy& p) { return p.policy->config().image_size; },
                             "Side S of the square camera images it reads.")
      .def_property_readonly("cameras", [](const PyPolicy& p) { return p.policy->config().cameras; },
                             "1 (agentview) or 2 (agentview, then wrist).")
      .def_property_readonly("state_dim", [](const PyPolicy& p) { return p.policy->config().state_dim; },
                             "Robot state features (16: lvla.sim state_layout 'pose', 2: 'gripper').")
      .def_property_readonly("state_layout",
                             [](const PyPolicy& p) {
                               return std::string(sim::state_layout_name(
                                   sim::state_layout_for_dim(static_cast<long>(p.policy->config().state_dim))));
                             },
                             "The lvla.sim.Env state_layout whose obs['state'] this policy reads.")
      .def_property_readonly("action_dim", [](const PyPolicy& p) { return p.policy->config().action_dim; }, "A, entries per action (7 for lvla.sim).")
      .def_property_readonly("horizon", [](const PyPolicy& p) { return p.policy->config().horizon; },
                             "H, actions per chunk.")
      .def_property_readonly("adapter_kind",
                             [](const PyPolicy& p) { return std::string(adapter_kind_name(p.policy->config().adapter.kind)); },
                             "The adapters on the backbone: 'none', 'lora', 'dual_lora' or 'experts'.")
      .def_property_readonly("vocabulary", [](const PyPolicy& p) { return p.policy->tokenizer().words(); },
                             "The tokenizer's words.")
      .def_property_readonly("trainable_parameters", [](const PyPolicy& p) { return p.policy->trainable_parameters(); },
                             "Scalars a training step would update (the adapters, or the unfrozen backbone parts).")
      .def_property(
          "inference_steps", [](const PyPolicy& p) { return p.policy->inference_steps(); },
          [](PyPolicy& p, int n) {
            std::lock_guard<std::mutex> g(p.lock.mutex);
            p.policy->set_inference_steps(n);
          },
          "Network evaluations per chunk (the checkpoint's by default).")
      .def_property(
          "sampling_temperature", [](const PyPolicy& p) { return p.policy->sampling_temperature(); },
          [](PyPolicy& p, double t) {
            std::lock_guard<std::mutex> g(p.lock.mutex);
            p.policy->set_sampling_temperature(t);
          },
          "Scale of the initial noise, 0 to 10 (1 samples the learned distribution).")
      .def_property(
          "merged_sampling", [](const PyPolicy& p) { return p.policy->merged_sampling(); },
          [](PyPolicy& p, bool on) {
            std::lock_guard<std::mutex> g(p.lock.mutex);
            p.policy->set_merged_sampling(on);
          },
          "Fold the decoder's adapters into its weights once per observation while sampling (docs/architecture.md).")
      .def_property(
          "state_normalizer", [](const PyPolicy& p) { return p.policy->state_normalizer(); },
          [](PyPolicy& p, const Normalizer& n) {
            LVLA_CHECK(n.dim() == p.policy->config().state_dim, "Policy.state_normalizer: expected ",
                       p.policy->config().state_dim, " features, got ", n.dim());
            std::lock_guard<std::mutex> g(p.lock.mutex);
            p.policy->state_normalizer() = n;
          },
          "The robot state's normaliser (a copy; assign a Normalizer of state_dim features to replace it).")
      .def_property(
          "action_normalizer", [](const PyPolicy& p) { return p.policy->action_normalizer(); },
          [](PyPolicy& p, const Normalizer& n) {
            LVLA_CHECK(n.dim() == p.policy->config().action_dim, "Policy.action_normalizer: expected ",
                       p.policy->config().action_dim, " features, got ", n.dim());
            std::lock_guard<std::mutex> g(p.lock.mutex);
            p.policy->action_normalizer() = n;
          },
          "The action normaliser (a copy; assign a Normalizer of action_dim features to replace it).")
      .def("__repr__", [](const PyPolicy& p) {
        const PolicyConfig& c = p.policy->config();
        return detail::cat("lvla.Policy('", p.path, "', image_size=", c.image_size, ", state_dim=", c.state_dim,
                           ", horizon=", c.horizon, ", adapter='", adapter_kind_name(c.adapter.kind), "')");
      });
}

// ---- lvla.lifelong --------------------------------------------------------------------------------

py::dict metrics_dict(const MetricsReport& r) {
  auto arr = [](const std::vector<double>& v) { return owned_array(std::vector<double>(v), {static_cast<py::ssize_t>(v.size())}); };
  py::dict d;
  d["SR"] = r.sr;
  d["FOR"] = r.avg_forgetting;
  d["ACC"] = r.avg_acc;
  d["FWT"] = r.avg_fwt;
  d["NBT"] = r.avg_nbt;
  d["AUC"] = r.avg_auc;
  d["ACC_t"] = arr(r.acc);
  d["FOR_i"] = arr(r.forgetting);
  d["FWT_k"] = arr(r.fwt);
  d["NBT_k"] = arr(r.nbt);
  d["AUC_k"] = arr(r.auc);
  d["final_success"] = arr(r.final_success);
  return d;
}

AccuracyMatrix accuracy_argument(const py::handle& a) {
  const auto m = input_array<double>(a, "accuracy", {-1, -1});
  return AccuracyMatrix(Mat<double>(Eigen::Map<const Mat<double>>(m.data(), m.shape(0), m.shape(1))));
}

py::dict method_dict(const MethodSpec& s) {
  auto replay = [](ReplayKind k) { return k == ReplayKind::Raw ? "raw" : k == ReplayKind::Prefix ? "prefix" : "none"; };
  auto distill = [](DistillKind k) {
    return k == DistillKind::OnReplay ? "on_replay" : k == DistillKind::OnCurrent ? "on_current" : "none";
  };
  py::dict d;
  d["name"] = s.name;
  d["adapter"] = adapter_kind_name(s.adapter);
  d["train_backbone"] = s.train_backbone;
  d["train_decoder"] = s.train_decoder;
  d["replay"] = replay(s.replay);
  d["distill"] = distill(s.distill);
  d["info_nce"] = s.info_nce;
  d["ewc"] = s.ewc;
  d["joint"] = s.joint;
  d["offline"] = s.offline;
  d["new_expert_per_task"] = s.new_expert_per_task;
  d["gate_tied_to_replay"] = s.gate_tied_to_replay;
  return d;
}

py::dict preset_dict(const lvla_pipeline::Preset& p) {
  py::dict d;
  d["name"] = p.name;
  d["demos_per_task"] = p.demos_per_task;
  d["steps_per_task"] = p.steps_per_task;
  d["joint_steps_factor"] = p.joint_steps_factor;
  d["joint_offline_factor"] = p.joint_offline_factor;
  d["eval_episodes"] = p.eval_episodes;
  d["final_episodes"] = p.final_episodes;
  d["batch"] = p.batch;
  d["replan"] = p.replan;
  return d;
}

/// What run_stream reports to a progress callback.
struct Progress {
  std::string event;  // "collect", "train", "eval", "done"
  std::string method, task;
  std::uint64_t seed = 0;
  int stage = 0, stages = 0, step = 0, steps = 0;
  double loss = std::nan("");
  std::vector<double> success;  // "eval": the seen tasks' success rates
};

/// One stream's record (as lvla_lifelong's run.json holds it, without the files).
struct StreamRecord {
  std::string method;
  std::uint64_t seed = 0;
  std::vector<std::string> order;
  AccuracyMatrix acc{1};
  bool offline = false;
  std::vector<double> train_seconds, eval_seconds, replay_bytes;
  std::vector<std::string> final_outcomes;
  std::vector<std::vector<double>> gate_alpha;
  std::vector<std::vector<double>> gate_train_alpha;  // per stage: {current rows, replay rows}
  Index trainable = 0;
  std::string policy_path;  // the saved final policy ("": not saved)
};

struct StreamOptions {
  lvla_pipeline::Preset preset;
  PolicyConfig pc;
  WordTokenizer vocab;
  std::string backbone;
  int eval_batch = 16;
  int progress_every = 10;
  std::string policy_dir;  // where the final policies go ("": nowhere)
};

// One seed's task order and its tasks' demonstrations, collected on first use and shared by the
// seed's methods (lvla_lifelong's SeedData).
struct SeedTasks {
  std::uint64_t seed = 0;
  std::vector<std::string> order;
  std::vector<std::unique_ptr<TaskData<float>>> data;

  const TaskData<float>& task(Index t, const StreamOptions& o, const std::function<void(const Progress&)>& report,
                              const std::string& method) {
    auto& d = data[static_cast<std::size_t>(t)];
    if (!d) {
      Progress p;
      p.event = "collect";
      p.method = method;
      p.seed = seed;
      p.task = order[static_cast<std::size_t>(t)];
      p.stage = static_cast<int>(t);
      p.stages = static_cast<int>(order.size());
      report(p);
      const lvla_pipeline::Preset& P = o.preset;
      const sim::EnvOptions eo = lvla_pipeline::env_options(o.pc, P.layout, P.drawer_approach, P.scenes);
      d = std::make_unique<TaskData<float>>(lvla_pipeline::collect_task_data(
          order[static_cast<std::size_t>(t)], P.demos_per_task,
          lvla_pipeline::stream_demo_seed(seed, static_cast<std::uint64_t>(t)), o.pc.horizon, eo, t, false));
    }
    return *d;
  }
};

// lvla_lifelong's run_stream with its default settings, without files, resumption or videos: the
// same demonstrations, training, evaluation episodes and samplers, so the same accuracy matrix.
StreamRecord run_one_stream(const std::string& method, SeedTasks& sd, const StreamOptions& o,
                            const std::function<void(const Progress&)>& report) {
  const lvla_pipeline::Preset& P = o.preset;
  const Index T = static_cast<Index>(sd.order.size());
  LearnerConfig lc;
  lc.batch_current = P.batch;
  lc.batch_replay = P.batch;
  lc.seed = sd.seed;
  const MethodSpec spec = method_spec(method);
  const int steps_task = lvla_pipeline::stage_steps(spec, P, T);
  PolicyConfig mpc = o.pc;
  if (spec.adapter == AdapterKind::Experts) mpc.adapter.max_experts = std::max(mpc.adapter.max_experts, T);
  PolicyLearner<float> L(spec, mpc, o.vocab, lc, o.backbone);
  L.policy().set_sampling_temperature(1.0);
  StreamRecord r;
  r.method = method;
  r.seed = sd.seed;
  r.order = sd.order;
  r.acc = AccuracyMatrix(T);
  r.offline = spec.offline;
  // the stream's evaluations: its seeded episodes, the tied gate's oracle (apps/pipeline.hpp)
  lvla_pipeline::StreamEvaluator evaluator(L.policy(), spec.gate_tied_to_replay, sd.order, P, o.pc, o.eval_batch, sd.seed);
  for (Index t = spec.offline ? T - 1 : 0; t < T; ++t) {
    Progress p;
    p.event = "train";
    p.method = method;
    p.seed = sd.seed;
    p.task = spec.offline ? std::string("all") : sd.order[static_cast<std::size_t>(t)];
    p.stage = static_cast<int>(t);
    p.stages = static_cast<int>(T);
    p.steps = steps_task;
    lvla_pipeline::StageHooks hooks;
    hooks.step = [&](const lvla_pipeline::StageStep& st) {
      if (st.step % o.progress_every != 0 && st.step != st.steps) return;
      p.step = st.step;
      p.loss = st.avg_loss;
      report(p);
    };
    const lvla_pipeline::StageResult sr = lvla_pipeline::run_stage(
        L, spec, t, T, steps_task, [&](Index i) -> const TaskData<float>& { return sd.task(i, o, report, method); },
        evaluator, P, hooks);
    if (!sr.gate_alpha.empty()) {
      r.gate_alpha.push_back(sr.gate_alpha);
      r.gate_train_alpha.push_back({sr.train_alpha_current, sr.train_alpha_replay});
    }
    for (Index i = 0; i <= t; ++i) r.acc.set(t, i, sr.success[static_cast<std::size_t>(i)]);
    if (t + 1 == T) r.final_outcomes = lvla_pipeline::outcome_strings(sr.outcomes);
    r.train_seconds.push_back(sr.train_seconds);
    r.eval_seconds.push_back(sr.eval_seconds);
    r.replay_bytes.push_back(sr.replay_bytes);
    r.trainable = L.trainable_parameters();
    Progress e = p;
    e.event = "eval";
    e.success = sr.success;
    report(e);
  }
  if (!o.policy_dir.empty()) {  // as lvla_lifelong's final_policy.safetensors
    r.policy_path = o.policy_dir + "/" + method + "_seed" + std::to_string(sd.seed) + ".safetensors";
    L.policy().save(r.policy_path);
  }
  return r;
}

py::dict record_dict(StreamRecord&& r) {
  py::dict d;
  d["method"] = r.method;
  d["seed"] = r.seed;
  d["order"] = r.order;
  Mat<double> a = r.acc.values();
  d["accuracy"] = owned_array(std::move(a));
  d["metrics"] = metrics_dict(r.offline ? compute_final_metrics(r.acc) : compute_metrics(r.acc));
  d["trainable_parameters"] = r.trainable;
  d["train_seconds"] = r.train_seconds;
  d["eval_seconds"] = r.eval_seconds;
  d["replay_bytes"] = r.replay_bytes;
  d["final_outcomes"] = r.final_outcomes;
  d["gate_alpha"] = r.gate_alpha;
  d["gate_train_alpha"] = r.gate_train_alpha;
  d["policy_path"] = r.policy_path.empty() ? py::object(py::none()) : py::object(py::str(r.policy_path));
  return d;
}

py::dict progress_dict(const Progress& p) {
  py::dict d;
  d["event"] = p.event;
  d["method"] = p.method;
  d["seed"] = p.seed;
  d["task"] = p.task;
  d["stage"] = p.stage;
  d["stages"] = p.stages;
  if (p.event == "train") {
    d["step"] = p.step;
    d["steps"] = p.steps;
    d["loss"] = p.loss;
  }
  if (p.event == "eval") d["success"] = p.success;
  return d;
}

void print_progress(const Progress& p) {
  std::string line;
  char b[256];
  if (p.event == "collect") {
    std::snprintf(b, sizeof b, "[%s seed %llu] collecting demonstrations of %s\n", p.method.c_str(),
                  static_cast<unsigned long long>(p.seed), p.task.c_str());
  } else if (p.event == "train") {
    const int width = 20, filled = p.steps > 0 ? width * p.step / p.steps : width;
    std::string bar(static_cast<std::size_t>(filled), '#');
    bar += std::string(static_cast<std::size_t>(width - filled), '.');
    std::snprintf(b, sizeof b, "\r[%s seed %llu] task %d/%d %-40s [%s] step %d/%d loss %.4f%s", p.method.c_str(),
                  static_cast<unsigned long long>(p.seed), p.stage + 1, p.stages, p.task.c_str(), bar.c_str(), p.step,
                  p.steps, p.loss, p.step == p.steps ? "\n" : "");
  } else if (p.event == "eval") {
    std::string s;
    for (double v : p.success) s += detail::cat(" ", static_cast<int>(std::lround(100 * v)), "%");
    std::snprintf(b, sizeof b, "[%s seed %llu] after task %d: success%s\n", p.method.c_str(),
                  static_cast<unsigned long long>(p.seed), p.stage + 1, s.c_str());
  } else {
    b[0] = '\0';
  }
  py::module_ sys = py::module_::import("sys");
  sys.attr("stderr").attr("write")(std::string(b));
  sys.attr("stderr").attr("flush")();
}

py::list run_stream(const py::object& methods_arg, const std::string& preset_name, const py::object& seeds_arg,
                    const std::string& backbone, const py::object& tasks_arg, const std::string& order_arg,
                    int demos, int steps, int eval_episodes, int final_episodes, int replan, int eval_batch,
                    const py::object& progress, int progress_every, const std::string& policy_dir) {
  std::vector<std::string> methods;
  if (py::isinstance<py::str>(methods_arg)) methods = {methods_arg.cast<std::string>()};
  else methods = methods_arg.cast<std::vector<std::string>>();
  LVLA_CHECK(!methods.empty(), "run_stream: no method given (lvla.lifelong.methods() lists them)");
  for (const std::string& mname : methods) method_spec(mname);  // validates the names
  std::vector<std::uint64_t> seeds;
  if (py::isinstance<py::int_>(seeds_arg)) seeds = {seeds_arg.cast<std::uint64_t>()};
  else seeds = seeds_arg.cast<std::vector<std::uint64_t>>();
  LVLA_CHECK(!seeds.empty(), "run_stream: no seed given");
  LVLA_CHECK(std::set<std::uint64_t>(seeds.begin(), seeds.end()).size() == seeds.size(), "run_stream: give each seed once");
  LVLA_CHECK(order_arg == "canonical" || order_arg == "reverse" || order_arg == "shuffle",
             "run_stream: order must be 'canonical', 'reverse' or 'shuffle', got '", order_arg, "'");
  for (auto kv : {std::make_pair("demos", demos), std::make_pair("steps", steps), std::make_pair("eval_episodes", eval_episodes),
                  std::make_pair("final_episodes", final_episodes), std::make_pair("replan", replan)})
    LVLA_CHECK(kv.second >= 0, "run_stream: ", kv.first, " must be >= 0 (0 keeps the preset's), got ", kv.second);
  LVLA_CHECK(eval_batch >= 1 && eval_batch <= 1024, "run_stream: eval_batch must be in [1, 1024], got ", eval_batch);
  LVLA_CHECK(progress_every >= 1, "run_stream: progress_every must be >= 1, got ", progress_every);
  LVLA_CHECK(progress.is_none() || py::isinstance<py::bool_>(progress) || PyCallable_Check(progress.ptr()),
             "run_stream: progress must be None, True (a progress bar on stderr) or a callable taking a dict");
  StreamOptions o;
  o.preset = lvla_pipeline::preset(preset_name);
  lvla_pipeline::Preset& P = o.preset;
  if (demos) P.demos_per_task = demos;
  if (steps) P.steps_per_task = steps;
  if (eval_episodes) P.eval_episodes = eval_episodes;
  if (final_episodes) P.final_episodes = final_episodes;
  else P.final_episodes = std::max(P.final_episodes, P.eval_episodes);
  LVLA_CHECK(P.final_episodes >= P.eval_episodes, "run_stream: final_episodes (", P.final_episodes,
             ") must be at least eval_episodes (", P.eval_episodes, ")");
  if (replan) P.replan = replan;
  o.eval_batch = eval_batch;
  o.progress_every = progress_every;
  o.backbone = backbone;
  o.policy_dir = policy_dir;
  if (!policy_dir.empty()) {
    std::error_code ec;
    std::filesystem::create_directories(policy_dir, ec);
    LVLA_CHECK(std::filesystem::is_directory(policy_dir), "run_stream: cannot create policy_dir '", policy_dir, "'",
               ec ? ": " + ec.message() : std::string());
  }
  {
    py::gil_scoped_release nogil;
    const auto header = VlaPolicy<float>::read_checkpoint_header(backbone);  // a missing file throws, naming it
    o.pc = header.first;
    o.vocab = header.second;
  }
  LVLA_CHECK(P.replan <= o.pc.horizon, "run_stream: replan ", P.replan, ": the policy predicts chunks of ", o.pc.horizon,
             " actions");
  std::vector<std::string> base_order = sim::task_names(sim::TaskSuite::Lifelong);
  std::vector<std::string> chosen;
  bool explicit_order = false;
  if (!tasks_arg.is_none()) {
    if (py::isinstance<py::int_>(tasks_arg)) {
      const int n = tasks_arg.cast<int>();
      LVLA_CHECK(n >= 1 && n <= static_cast<int>(base_order.size()), "run_stream: tasks must be in [1, ",
                 base_order.size(), "] (the first tasks of the order), got ", n);
      chosen.resize(static_cast<std::size_t>(n));
    } else {
      chosen = tasks_arg.cast<std::vector<std::string>>();
      LVLA_CHECK(!chosen.empty(), "run_stream: tasks is an empty list");
      for (const std::string& t : chosen) sim::find_task(t);
      explicit_order = true;
    }
  }
  const bool callback = !progress.is_none() && !py::isinstance<py::bool_>(progress);
  const bool bar = py::isinstance<py::bool_>(progress) && progress.cast<bool>();
  std::function<void(const Progress&)> report = [&](const Progress& p) {
    py::gil_scoped_acquire gil;
    if (PyErr_CheckSignals() != 0) throw py::error_already_set();  // Ctrl-C stops the stream here
    if (callback) progress(progress_dict(p));
    else if (bar) print_progress(p);
  };
  std::vector<StreamRecord> records;
  {
    py::gil_scoped_release nogil;
    for (std::uint64_t seed : seeds) {
      SeedTasks sd;
      sd.seed = seed;
      if (explicit_order) {
        sd.order = chosen;
      } else {
        sd.order = base_order;
        if (order_arg == "reverse") std::reverse(sd.order.begin(), sd.order.end());
        if (order_arg == "shuffle") {
          Rng orng(seed * 7919 + 1);
          orng.shuffle(sd.order);
        }
        if (!chosen.empty()) sd.order.resize(chosen.size());
      }
      sd.data.resize(sd.order.size());
      for (const std::string& mname : methods) records.push_back(run_one_stream(mname, sd, o, report));
    }
  }
  py::list out;
  for (StreamRecord& r : records) out.append(record_dict(std::move(r)));
  return out;
}

void bind_lifelong_module(py::module_& m) {
  m.doc() = "The lifelong methods, the presets, the metrics and the lifelong stream (docs/lifelong.md, docs/metrics.md).";
  m.def("methods", &method_names, "Names of the lifelong methods (lifelong_vla, er, sft, ...).");
  m.def("method_spec", [](const std::string& name) { return method_dict(method_spec(name)); }, py::arg("name"),
        "What a method is made of: adapter, replay, distillation, baselines' switches (a dict).");
  m.def("presets", [] { return std::vector<std::string>{"tiny", "small", "paper"}; },
        "Names of the presets: 'tiny' (a smoke test), 'small', 'paper'.");
  m.def("preset", [](const std::string& name) { return preset_dict(lvla_pipeline::preset(name)); }, py::arg("name"),
        "A preset's sizes: demonstrations and steps per task, evaluation episodes, batch, replan (a dict).");
  m.def("metrics", [](const py::handle& a, bool offline) {
          const AccuracyMatrix acc = accuracy_argument(a);
          return metrics_dict(offline ? compute_final_metrics(acc) : compute_metrics(acc));
        },
        py::arg("accuracy"), py::arg("offline") = false,
        R"doc(The metrics of an accuracy matrix a[t][i] (T, T) float64 (success on task i after stage t, NaN
where not evaluated): SR, FOR, ACC (the mean ACC_t), FWT, NBT, AUC and their per-task arrays
ACC_t, FOR_i, FWT_k, NBT_k, AUC_k, final_success (docs/metrics.md). offline: only the final row is
evaluated (joint_offline).)doc");
  m.def("run_stream", &run_stream, py::arg("methods"), py::kw_only(), py::arg("preset") = "tiny",
        py::arg("seeds") = std::vector<std::uint64_t>{0}, py::arg("backbone") = "data/backbone.safetensors",
        py::arg("tasks") = py::none(), py::arg("order") = "canonical", py::arg("demos") = 0, py::arg("steps") = 0,
        py::arg("eval_episodes") = 0, py::arg("final_episodes") = 0, py::arg("replan") = 0, py::arg("eval_batch") = 16,
        py::arg("progress") = py::none(), py::arg("progress_every") = 10, py::arg("policy_dir") = "",
        R"doc(Runs the lifelong stream of lvla_lifelong for each method and seed and returns one dict per run.

methods: a name or a list (lvla.lifelong.methods()); preset 'tiny', 'small' or 'paper' (demos, steps,
eval_episodes, final_episodes, replan override it when > 0); seeds an int or a list; tasks None (the
10 lifelong tasks), an int n (the first n of the order) or a list of task names (that order);
order 'canonical', 'reverse' or 'shuffle' (seeded by the seed); policy_dir, when given, receives
each run's final policy as <method>_seed<seed>.safetensors (lvla.Policy loads it). Per task it collects the expert's
demonstrations, trains and evaluates every task seen so far, with the same seeds as
lvla_lifelong's defaults, so the accuracy matrix is lvla_lifelong's for the same settings.

progress: None, True (a progress bar on stderr) or a callable given a dict {'event': 'collect' |
'train' | 'eval', 'method', 'seed', 'task', 'stage', 'stages', and 'step', 'steps', 'loss' (train) or
'success' (eval)}, called with the GIL held every progress_every steps; an exception it raises
(or Ctrl-C) stops the stream. The GIL is released while the stream runs.

Each run: {'method', 'seed', 'order', 'accuracy' (T, T) float64, 'metrics' (lvla.lifelong.metrics's
dict), 'trainable_parameters', 'train_seconds', 'eval_seconds', 'replay_bytes', 'final_outcomes',
'gate_alpha' (a dual LoRA with a prefix cache: the gate's mean alpha on the cache's samples of
each seen task, after each stage), 'gate_train_alpha' (the same methods: per stage, the gate's
mean alpha during training on current and on replay rows, NaN where there were none),
'policy_path' (the saved final policy, or None)}.)doc");
}

// ---- lvla._timing -------------------------------------------------------------------------------------

void bind_timing(py::module_& m) {
  m.doc() = "C++ loops of the calls the Python benchmark times (benchmarks/python_overhead.py); not a user API.";
  m.def(
      "act_loop",
      [](PyPolicy& p, const py::handle& images, const std::string& instruction, const py::handle& state, int n) {
        const auto img = images_argument(p, images, "act_loop: images");
        const Vec<float> st = state_argument(p, state, "act_loop: state");
        std::vector<double> secs;
        py::gil_scoped_release nogil;
        std::lock_guard<std::mutex> g(p.lock.mutex);
        const TextTokens text = p.policy->encode_text(instruction);
        Rng rng(0);
        for (int i = 0; i < n; ++i) {
          const auto t0 = std::chrono::steady_clock::now();
          const Mat<float> chunk = p.policy->act(img.data(), text, st, rng, p.ws);
          secs.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
          if (!chunk.allFinite()) throw Error("act_loop: a chunk is not finite");
        }
        return secs;
      },
      py::arg("policy"), py::arg("images"), py::arg("instruction"), py::arg("state"), py::arg("n"),
      "Seconds of each of n VlaPolicy::act calls made from C++ on one observation.");
}

}  // namespace

void bind_policy(py::module_& m) {
  bind_normalizer(m);
  bind_policy_class(m);
  py::module_ t = m.def_submodule("_timing");
  bind_timing(t);
}

void bind_lifelong(py::module_& m) { bind_lifelong_module(m); }

}  // namespace lvla_python
