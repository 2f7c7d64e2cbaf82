// Online elastic weight consolidation (the EWC baseline): after each task the Fisher
// information F of every trained parameter group is F = gamma F_old + F_task, F_task the squared
// gradients of the task loss averaged over a few batches, and the anchor theta* the parameters at
// the end of the task. Training then adds the penalty lambda/2 sum F (theta - theta*)^2.
#pragma once

#include <map>
#include <string>

#include "lvla/core/param_store.hpp"
#include "lvla/io/safetensors.hpp"

namespace lvla {

template <class S>
class OnlineEwc {
 public:
  bool empty() const { return fisher_.empty(); }

  /// \brief Folds one task's Fisher estimate (group name -> squared-gradient means) in with
  /// decay `gamma` and anchors every such group at its current values in `store`.
  void absorb(const std::map<std::string, Vec<S>>& task_fisher, const ParamStore<S>& store, double gamma) {
    for (const auto& kv : task_fisher) {
      auto it = fisher_.find(kv.first);
      if (it == fisher_.end()) fisher_[kv.first] = kv.second;
      else it->second = S(gamma) * it->second + kv.second;
      anchor_[kv.first] = store.group(kv.first).value;
    }
  }

  /// \brief Adds lambda F (theta - theta*) to the gradients of the unfrozen groups; returns
  /// lambda/2 sum F (theta - theta*)^2.
  double penalty(ParamStore<S>& store, double lambda) const {
    double pen = 0;
    for (const auto& kv : fisher_) {
      auto& g = store.group(kv.first);
      if (g.options.frozen) continue;
      const Vec<S> diff = g.value - anchor_.at(kv.first);
      pen += 0.5 * lambda * static_cast<double>((kv.second.array() * diff.array().square()).sum());
      g.grad += S(lambda) * (kv.second.array() * diff.array()).matrix();
    }
    return pen;
  }

  /// \brief The state as tensors `fisher.<group>` and `anchor.<group>`.
  TensorDict tensors() const {
    TensorDict out;
    for (const auto& kv : fisher_) {
      out.push_back(make_tensor<S>("fisher." + kv.first, {static_cast<std::uint64_t>(kv.second.size())}, kv.second.data()));
      const Vec<S>& a = anchor_.at(kv.first);
      out.push_back(make_tensor<S>("anchor." + kv.first, {static_cast<std::uint64_t>(a.size())}, a.data()));
    }
    return out;
  }
  /// \brief Restores tensors() (all-or-nothing): names must be fisher.<group> / anchor.<group>
  /// in pairs of one size, each pair naming a group of `store` and of that group's size (penalty()
  /// indexes the group with them), values finite (Fisher values >= 0); throws lvla::Error naming
  /// the tensor otherwise, leaving the state as it was.
  void load_tensors(const TensorDict& tensors, const ParamStore<S>& store) {
    std::map<std::string, Vec<S>> fisher, anchor;
    for (const NamedTensor& t : tensors) {
      const bool f = t.name.rfind("fisher.", 0) == 0, a = t.name.rfind("anchor.", 0) == 0;
      LVLA_CHECK((f || a) && t.name.size() > 7, "OnlineEwc::load_tensors: unexpected tensor '", t.name,
                 "' (expected fisher.<group> and anchor.<group>)");
      const std::vector<S> v = tensor_values<S>(t);
      Vec<S> x = Eigen::Map<const Vec<S>>(v.data(), static_cast<Index>(v.size()));
      LVLA_CHECK(x.allFinite() && (!f || x.minCoeff() >= S(0) || x.size() == 0), "OnlineEwc::load_tensors: tensor '", t.name,
                 "' holds ", f ? "negative, " : "", "NaN or Inf values");
      (f ? fisher : anchor)[t.name.substr(7)] = std::move(x);
    }
    for (const auto& kv : fisher) {
      const auto it = anchor.find(kv.first);
      LVLA_CHECK(it != anchor.end() && it->second.size() == kv.second.size(), "OnlineEwc::load_tensors: fisher.", kv.first,
                 " has no anchor of its size");
      LVLA_CHECK(store.has_group(kv.first), "OnlineEwc::load_tensors: fisher.", kv.first,
                 " names no parameter group of the model (a state saved for another model?)");
      LVLA_CHECK(kv.second.size() == store.group(kv.first).value.size(), "OnlineEwc::load_tensors: fisher.", kv.first,
                 " has ", kv.second.size(), " values, the model's group '", kv.first, "' ",
                 store.group(kv.first).value.size(), " (a state saved for another model?)");
    }
    LVLA_CHECK(fisher.size() == anchor.size(), "OnlineEwc::load_tensors: every anchor needs its fisher tensor");
    fisher_ = std::move(fisher);
    anchor_ = std::move(anchor);
  }

 private:
  std::map<std::string, Vec<S>> fisher_, anchor_;
};

}  // namespace lvla
