// The learner's state on disk (PolicyLearner::save_state / load_state): one snapshot directory
// between tasks (policy, teacher, optimizer, replay memory, EWC, auxiliary head, learner.json with
// the generators, the caller's extra files and the manifest), published whole. See
// docs/checkpoints.md.
#pragma once

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>

#include <nlohmann/json.hpp>

#include "lvla/io/atomic_file.hpp"
#include "lvla/io/safetensors.hpp"
#include "lvla/io/snapshot.hpp"
#include "lvla/lifelong/learner.hpp"

namespace lvla {

namespace detail {
// A generator state as JSON (64-bit words as decimal strings: JSON numbers are doubles).
inline nlohmann::json rng_json(const Rng::State& st) {
  nlohmann::json j;
  for (int i = 0; i < 4; ++i) j["s"].push_back(std::to_string(st.s[i]));
  j["has_spare"] = st.has_spare;
  std::uint64_t bits;
  std::memcpy(&bits, &st.spare, sizeof bits);
  j["spare_bits"] = std::to_string(bits);
  return j;
}
// A 64-bit word written by rng_json: decimal digits only, all of them ("-1" and "12abc" are refused).
inline std::uint64_t rng_word(const nlohmann::json& j) {
  const std::string text = j.get<std::string>();
  LVLA_CHECK(!text.empty() && text.size() <= 20 && text.find_first_not_of("0123456789") == std::string::npos,
             "Learner::load_state: bad generator state: a word must be a decimal integer in [0, 2^64), got '", text, "'");
  return std::stoull(text);  // out of range (> 2^64 - 1) throws, reported below
}
inline Rng::State rng_from_json(const nlohmann::json& j) {
  Rng::State st{};
  try {
    LVLA_CHECK(j.is_object() && j.contains("s") && j["s"].is_array() && j["s"].size() == 4,
               "Learner::load_state: bad generator state: 's' must be an array of 4 words");
    for (int i = 0; i < 4; ++i) st.s[i] = rng_word(j.at("s").at(static_cast<std::size_t>(i)));
    LVLA_CHECK(st.s[0] != 0 || st.s[1] != 0 || st.s[2] != 0 || st.s[3] != 0,
               "Learner::load_state: bad generator state: all four words are 0 (not a state this generator reaches)");
    st.has_spare = j.at("has_spare").get<bool>();
    const std::uint64_t bits = rng_word(j.at("spare_bits"));
    std::memcpy(&st.spare, &bits, sizeof bits);
    LVLA_CHECK(!st.has_spare || std::isfinite(st.spare),
               "Learner::load_state: bad generator state: the spare normal draw is not finite");
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {
    throw Error(detail::cat("Learner::load_state: bad generator state: ", e.what()));
  }
  return st;
}
}  // namespace detail

template <class S>
void PolicyLearner<S>::save_state(const std::string& target,
                                  const std::map<std::string, std::string>& extra_files) const {
  LVLA_CHECK(current_ == nullptr, "Learner::save_state: only between tasks (end_task first)");
  static const char* const own[] = {"policy.safetensors", "teacher.safetensors", "optimizer.safetensors",
                                    "replay.safetensors", "ewc.safetensors", "aux_head.safetensors",
                                    "aux_optimizer.safetensors", "learner.json", kSnapshotManifest};
  for (const auto& kv : extra_files) {
    LVLA_CHECK(!kv.first.empty() && kv.first[0] != '.' && kv.first.find('/') == std::string::npos, "Learner::save_state: "
               "extra file name '", kv.first, "' must be a plain file name");
    for (const char* o : own)
      LVLA_CHECK(kv.first != o, "Learner::save_state: extra file '", kv.first, "' would replace the learner's own");
  }
  SnapshotWriter snap(target, "Learner::save_state");
  const std::string& dir = snap.staging();
  policy_->save(dir + "/policy.safetensors");
  if (teacher_) teacher_->save(dir + "/teacher.safetensors");
  opt_->save_state(dir + "/optimizer.safetensors");
  memory_.save(dir + "/replay.safetensors");
  safetensors_save(dir + "/ewc.safetensors", ewc_.tensors());
  if (aux_) {  // the auxiliary head: (targets, width + 1) values of its one group, and its optimizer
    const Vec<S>& v = aux_->store().group(AuxHead<S>::kGroup).value;
    safetensors_save(dir + "/aux_head.safetensors",
                     TensorDict{make_tensor<S>("aux_head", {static_cast<std::uint64_t>(aux_->targets()),
                                                            static_cast<std::uint64_t>(aux_->features() + 1)}, v.data())});
    aux_->optimizer().save_state(dir + "/aux_optimizer.safetensors");
  }
  nlohmann::json j;
  j["method"] = method_.name;
  j["tasks_done"] = tasks_done_;
  j["last_task_id"] = last_task_id_;
  j["normalizers_fitted"] = normalizers_fitted_;
  j["rng"] = detail::rng_json(rng_.state());
  j["eval_rng"] = detail::rng_json(eval_rng_.state());
  write_file_atomic(dir + "/learner.json", j.dump(2), "Learner::save_state");
  for (const auto& kv : extra_files) write_file_atomic(dir + "/" + kv.first, kv.second, "Learner::save_state");
  snap.commit({{"method", method_.name}, {"tasks_done", tasks_done_}});
}

template <class S>
void PolicyLearner<S>::load_state(const std::string& dir) {
  LVLA_CHECK(current_ == nullptr && tasks_done_ == 0, "Learner::load_state: load into a fresh learner");
  snapshot_verify(dir, "Learner::load_state");
  std::ifstream f(dir + "/learner.json");
  LVLA_CHECK(f.good(), "Learner::load_state: no complete learner state in '", dir, "' (learner.json missing)");
  nlohmann::json j;
  try {
    f >> j;
  } catch (const std::exception& e) {
    throw Error(detail::cat("Learner::load_state: ", dir, "/learner.json is not valid JSON: ", e.what()));
  }
  LVLA_CHECK(j.is_object() && j.contains("method") && j["method"].is_string(), "Learner::load_state: ", dir,
             "/learner.json is not a learner state (an object naming its method)");
  LVLA_CHECK(j["method"].get<std::string>() == method_.name, "Learner::load_state: '", dir, "' holds method '",
             j["method"].get<std::string>(), "', this learner is '", method_.name, "'");
  LVLA_CHECK(j.is_object() && j.contains("tasks_done") && j["tasks_done"].is_number_integer() &&
                 j["tasks_done"].get<long long>() >= 0 && j["tasks_done"].get<long long>() <= 1000000 &&
                 j.contains("normalizers_fitted") && j["normalizers_fitted"].is_boolean() && j.contains("rng") &&
                 j.contains("eval_rng"),
             "Learner::load_state: ", dir, "/learner.json lacks tasks_done (an integer >= 0), normalizers_fitted, rng or eval_rng");
  const int done = j["tasks_done"].get<int>();
  std::int64_t last_task_id = -1;  // states saved before it was recorded: unknown
  if (j.contains("last_task_id")) {
    LVLA_CHECK(j["last_task_id"].is_number_integer() && j["last_task_id"].get<long long>() >= -1,
               "Learner::load_state: ", dir, "/learner.json has a last_task_id that is not an integer >= -1");
    last_task_id = j["last_task_id"].get<std::int64_t>();
  }
  const Rng::State rng_state = detail::rng_from_json(j["rng"]), eval_rng_state = detail::rng_from_json(j["eval_rng"]);
  if (method_.new_expert_per_task)
    LVLA_CHECK(done <= policy_->adapters()->config().max_experts, "Learner::load_state: ", dir, " has ", done,
               " finished tasks, more than the policy's ", policy_->adapters()->config().max_experts, " experts");
  const bool has_aux = std::filesystem::exists(dir + "/aux_head.safetensors");
  LVLA_CHECK(has_aux == (cfg_.aux_weight > 0) || (!has_aux && done == 0),
             "Learner::load_state: '", dir, "' was ", has_aux ? "" : "not ", "trained with an auxiliary loss, this "
             "learner has aux_weight = ", cfg_.aux_weight, "; build it with the settings of that run");

  // Transactional: every part is read and checked into staging copies first; the learner changes
  // only once all of them loaded. The two policies load last (each load is itself all-or-nothing)
  // and the first is restored from an in-memory copy if the second fails.
  AdamW<S> opt(*opt_);
  opt.load_state(dir + "/optimizer.safetensors");
  ReplayMemory<S> memory(memory_);
  memory.load(dir + "/replay.safetensors", policy_->config());
  OnlineEwc<S> ewc(ewc_);
  ewc.load_tensors(safetensors_load(dir + "/ewc.safetensors").tensors, policy_->params());
  std::unique_ptr<AuxHead<S>> aux;
  if (has_aux) {
    const SafetensorsContents h = safetensors_load(dir + "/aux_head.safetensors");
    const Index c = policy_->config().width;
    LVLA_CHECK(h.tensors.size() == 1 && h.tensors[0].shape.size() == 2 && h.tensors[0].shape[0] > 0 &&
                   h.tensors[0].shape[0] <= (std::uint64_t(1) << 20) &&
                   h.tensors[0].shape[1] == static_cast<std::uint64_t>(c + 1),
               "Learner::load_state: ", dir, "/aux_head.safetensors is not an auxiliary head of width ", c);
    const std::vector<S> v = tensor_values<S>(h.tensors[0]);
    aux = std::make_unique<AuxHead<S>>(static_cast<Index>(h.tensors[0].shape[0]), c, cfg_.lr_lora);
    aux->store().group(AuxHead<S>::kGroup).value = Eigen::Map<const Vec<S>>(v.data(), static_cast<Index>(v.size()));
    aux->optimizer().load_state(dir + "/aux_optimizer.safetensors");
  }
  if (teacher_) {
    VlaPolicy<S> before(policy_->config(), policy_->tokenizer(), cfg_.seed);
    before.copy_from(*policy_);
    policy_->load(dir + "/policy.safetensors");
    try {
      teacher_->load(dir + "/teacher.safetensors");
    } catch (...) {
      policy_->copy_from(before);
      throw;
    }
  } else {
    policy_->load(dir + "/policy.safetensors");
  }
  if (contexts_cached()) {  // replay files hold no gate contexts: the same numbers again
    memory.set_raw_contexts(
        [&](const std::uint8_t* images, const TextTokens& text) { return policy_->gate_context(images, text, ws_); });
  }
  // Nothing below can fail.
  if (method_.new_expert_per_task)
    for (int t = 1; t < done; ++t) policy_->adapters()->activate_next_expert(policy_->params());
  *opt_ = std::move(opt);
  memory_ = std::move(memory);
  ewc_ = std::move(ewc);
  if (aux) aux_ = std::move(aux);
  rng_.set_state(rng_state);
  eval_rng_.set_state(eval_rng_state);
  normalizers_fitted_ = j.at("normalizers_fitted").get<bool>();
  tasks_done_ = done;
  last_task_id_ = last_task_id;
}

}  // namespace lvla
