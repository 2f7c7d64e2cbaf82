// The lifelong methods as data: a MethodSpec says which adapter rides on the frozen backbone
// (none + trainable backbone for SFT, single LoRA, dual gated LoRA, per-task experts), which
// replay (none, raw samples, the prefix cache), which distillation (on replay samples as
// LifelongVLA, on current samples as LwF), and the InfoNCE / EWC / joint-data switches of the
// paper's baselines (Tables 1-3). Joint's sampling over the seen tasks is here too.
#pragma once

#include <string>
#include <utility>
#include <vector>

#include "lvla/core/error.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/lifelong/task_data.hpp"
#include "lvla/lora/adapted_linear.hpp"

namespace lvla {

enum class ReplayKind { None, Raw, Prefix };
enum class DistillKind { None, OnReplay, OnCurrent };

/// \brief What distinguishes one lifelong method from another.
struct MethodSpec {
  std::string name;
  AdapterKind adapter = AdapterKind::Lora;
  bool train_backbone = false;      ///< SFT: fine-tune every backbone weight
  /// Fine-tune the action expert's weights (state / action projections, action-time MLP,
  /// decoder, output head) at lr_backbone while the prefix encoder stays frozen (and cached);
  /// with adapter None it replaces the adapters by the whole decoder (a capacity check for Joint)
  bool train_decoder = false;
  ReplayKind replay = ReplayKind::None;
  DistillKind distill = DistillKind::None;
  bool info_nce = false;            ///< InfoNCE anchor between student and teacher features on replay
  bool ewc = false;                 ///< online EWC penalty on the trainable parameters
  bool joint = false;               ///< train on the union of all tasks seen so far
  /// Joint, trained once on every task's data and evaluated once at the end (the paper's Joint
  /// upper bound): the learner is joint; an experiment hands it the other tasks through
  /// restore_seen_task after begin_task(first task) and fills only the accuracy matrix's final
  /// row (compute_final_metrics)
  bool offline = false;
  bool new_expert_per_task = false; ///< AtomicVLA-style: freeze old experts, open a new one
  /// Dual LoRA ablation: alpha is not the gate's but tied to the replay mask, 0 on current samples
  /// (short-term pathway) and 1 on replayed ones (long-term), so the pathways take the roles the
  /// paper gives them; the teacher gives the task it learned last alpha 0 and older ones 1. The
  /// gate stays untrained: evaluate with a known task (lvla_lifelong uses the oracle: 0 on the
  /// newest task, 1 on the others; docs/experiments/tied-gate.md).
  bool gate_tied_to_replay = false;
};

/// \brief The named methods (the paper's Tables 1-3 and the ablations).
inline std::vector<std::string> method_names() {
  return {"lifelong_vla", "sft",  "lwf_lora", "er",  "info_vla", "atomic_vla",
          "joint",        "ewc",  "lifelong_vla_raw_replay",     "lifelong_vla_single_lora",
          "joint_offline", "lifelong_vla_tied_gate"};
}

inline MethodSpec method_spec(const std::string& name) {
  MethodSpec m;
  m.name = name;
  if (name == "lifelong_vla") {
    m.adapter = AdapterKind::DualLora;
    m.replay = ReplayKind::Prefix;
    m.distill = DistillKind::OnReplay;
  } else if (name == "sft") {
    m.adapter = AdapterKind::None;
    m.train_backbone = true;
  } else if (name == "lwf_lora") {
    m.distill = DistillKind::OnCurrent;
  } else if (name == "er") {
    m.replay = ReplayKind::Raw;
  } else if (name == "info_vla") {
    m.replay = ReplayKind::Raw;
    m.info_nce = true;
  } else if (name == "atomic_vla") {
    m.adapter = AdapterKind::Experts;
    m.replay = ReplayKind::Prefix;
    m.new_expert_per_task = true;
  } else if (name == "joint") {
    m.joint = true;
  } else if (name == "joint_offline") {
    m.joint = true;
    m.offline = true;
  } else if (name == "ewc") {
    m.ewc = true;
  } else if (name == "lifelong_vla_raw_replay") {
    m.adapter = AdapterKind::DualLora;
    m.replay = ReplayKind::Raw;
    m.distill = DistillKind::OnReplay;
  } else if (name == "lifelong_vla_tied_gate") {
    m.adapter = AdapterKind::DualLora;
    m.replay = ReplayKind::Prefix;
    m.distill = DistillKind::OnReplay;
    m.gate_tied_to_replay = true;
  } else if (name == "lifelong_vla_single_lora") {
    m.replay = ReplayKind::Prefix;
    m.distill = DistillKind::OnReplay;
  } else {
    std::string known;
    for (const std::string& n : method_names()) known += (known.empty() ? "" : ", ") + n;
    throw Error(detail::cat("method_spec: unknown method '", name, "' (known: ", known, ")"));
  }
  return m;
}

/// \brief One current sample of a Joint learner: (index into `tasks`, index into that task's
/// samples): a uniformly chosen task, then a uniform sample of it, so every task weighs the same
/// (drawing from the union of the samples instead was worse: docs/experiments/joint-sampling.md).
/// Every task must hold at least one sample.
template <class S>
std::pair<std::size_t, std::size_t> draw_joint_sample(const std::vector<const TaskData<S>*>& tasks, Rng& rng) {
  LVLA_CHECK(!tasks.empty(), "draw_joint_sample: no tasks to draw from");
  const std::size_t t = static_cast<std::size_t>(rng.uniform_int(tasks.size()));
  LVLA_CHECK(!tasks[t]->samples.empty(), "draw_joint_sample: task '", tasks[t]->name, "' has no samples");
  return {t, static_cast<std::size_t>(rng.uniform_int(tasks[t]->samples.size()))};
}

}  // namespace lvla
