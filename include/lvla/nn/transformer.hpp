// A stack of pre-norm transformer blocks with a final norm, optionally attending to memory
// tokens (the same memory for every layer: a decoder reading a cached prefix h_pre).
#pragma once

#include <string>
#include <vector>

#include "lvla/nn/block.hpp"

namespace lvla {

struct TransformerConfig {
  BlockConfig block{};
  Index layers = 1;
  bool final_norm = true;
  void validate(const char* who) const {
    block.validate(who);
    LVLA_CHECK(layers > 0, who, ": layers must be > 0, got ", layers);
  }
};

template <class S>
struct TransformerParams {
  std::vector<BlockParams<S>> blocks;
  NormParams<S> norm;
  mutable NormParams<S> dnorm;  // gradient views into the store (see Linear::dw)
  bool norm_trainable = true;
};

template <class S>
struct TransformerMemory {
  std::vector<BlockMemory<S>> blocks;
  Index batch = 0;
};

template <class S>
struct TransformerCache {
  std::vector<Mat<S>> acts;  // layers + 1 activations: acts[0] = x, acts[l+1] = block l output
  std::vector<BlockCache<S>> blocks;
  NormCache<S> norm;
  Mat<S> dcur, dprev;
};

/// \brief Registers `name`.blocks.<l>.* and `name`.norm.*; sizes p.blocks first.
template <class S>
void transformer_register(ParamStore<S>& store, const std::string& group, const std::string& name,
                          const TransformerConfig& cfg, TransformerParams<S>& p) {
  cfg.validate("transformer_register");
  p.blocks.resize(static_cast<std::size_t>(cfg.layers));
  for (Index l = 0; l < cfg.layers; ++l)
    block_register(store, group, detail::cat(name, ".blocks.", l), cfg.block,
                   p.blocks[static_cast<std::size_t>(l)]);
  if (cfg.final_norm) norm_register(store, group, name + ".norm", cfg.block.dim, cfg.block.norm, p.norm, &p.dnorm);
}

template <class S>
void transformer_init(const TransformerConfig& cfg, TransformerParams<S>& p, Rng& rng) {
  for (BlockParams<S>& b : p.blocks) block_init(cfg.block, b, rng);
  if (cfg.final_norm) norm_init(p.norm);
}

template <class S>
void transformer_set_trainable(TransformerParams<S>& p, bool trainable) {
  for (BlockParams<S>& b : p.blocks) block_set_trainable(b, trainable);
  p.norm_trainable = trainable;
}

/// \brief Per-layer normalised and projected memory m (B*Tm, C) (the prefix KV cache).
template <class S>
void transformer_memory_forward(const TransformerConfig& cfg, const TransformerParams<S>& p,
                                const CRef<S>& m, Index batch, TransformerMemory<S>& mem,
                                const AdapterContext<S>& actx, GemmWorkspace<S>& ws) {
  cfg.validate("transformer_memory_forward");
  check_cols("transformer_memory_forward: memory", m.cols(), cfg.block.dim);
  mem.blocks.resize(p.blocks.size());
  mem.batch = batch;
  for (std::size_t l = 0; l < p.blocks.size(); ++l)
    block_memory_forward(cfg.block, p.blocks[l], m, batch, mem.blocks[l], actx, ws);
}

/// \brief Adds dL/dm into *dm from the memory gradients left by transformer_backward.
template <class S>
void transformer_memory_backward(const TransformerConfig& cfg, const TransformerParams<S>& p,
                                 TransformerMemory<S>& mem, NoDeduce<Mat<S>>* dm,
                                 const AdapterContext<S>& actx, GemmWorkspace<S>& ws) {
  LVLA_CHECK(mem.blocks.size() == p.blocks.size(), "transformer_memory_backward: memory was prepared for ",
             mem.blocks.size(), " layers, model has ", p.blocks.size(), " (run transformer_memory_forward first)");
  for (std::size_t l = 0; l < p.blocks.size(); ++l)
    block_memory_backward(cfg.block, p.blocks[l], mem.batch, mem.blocks[l], dm, actx, ws);
}

/// \brief y = stack(x; memory).  x (B*T, C), y (B*T, C) sized by the caller.
template <class S>
void transformer_forward(const TransformerConfig& cfg, const TransformerParams<S>& p,
                         const CRef<S>& x, Index batch, const NoDeduce<TransformerMemory<S>>* mem,
                         const Mask* mask, const Mask* key_valid, MRef<S> y,
                         TransformerCache<S>& cache, const AdapterContext<S>& actx,
                         GemmWorkspace<S>& ws) {
  cfg.validate("transformer_forward");
  LVLA_CHECK(static_cast<Index>(p.blocks.size()) == cfg.layers, "transformer_forward: ",
             p.blocks.size(), " blocks registered, config says ", cfg.layers);
  LVLA_CHECK(!mem || mem->blocks.size() == p.blocks.size(),
             "transformer_forward: memory was prepared for ", mem ? mem->blocks.size() : 0, " layers, model has ",
             p.blocks.size());
  check_shape("transformer_forward: y", y.rows(), y.cols(), x.rows(), cfg.block.dim);
  const std::size_t nl = p.blocks.size();
  cache.acts.resize(nl + 1);
  cache.blocks.resize(nl);
  ensure_shape(cache.acts[0], x.rows(), x.cols());
  cache.acts[0] = x;
  for (std::size_t l = 0; l < nl; ++l) {
    ensure_shape(cache.acts[l + 1], x.rows(), x.cols());
    block_forward(cfg.block, p.blocks[l], cache.acts[l], batch, mem ? &mem->blocks[l] : nullptr, mask,
                  key_valid, cache.acts[l + 1], cache.blocks[l], actx, ws);
  }
  if (cfg.final_norm)
    norm_forward(cfg.block.norm, p.norm, cache.acts[nl], y, cache.norm);
  else
    y = cache.acts[nl];
}

/// \brief Adds dL/dx into dx; leaves memory k/v gradients in *mem for
/// transformer_memory_backward.
template <class S>
void transformer_backward(const TransformerConfig& cfg, const TransformerParams<S>& p,
                          TransformerCache<S>& cache, NoDeduce<TransformerMemory<S>>* mem, const CRef<S>& dy,
                          MRef<S> dx, const AdapterContext<S>& actx, GemmWorkspace<S>& ws) {
  const std::size_t nl = p.blocks.size();
  LVLA_CHECK(cache.acts.size() == nl + 1, "transformer_backward: run transformer_forward first");
  LVLA_CHECK(!mem || mem->blocks.size() == nl, "transformer_backward: memory was prepared for ",
             mem ? mem->blocks.size() : 0, " layers, model has ", nl);
  const Index n = cache.acts[0].rows(), c = cache.acts[0].cols();
  check_shape("transformer_backward: dy", dy.rows(), dy.cols(), n, c);
  check_shape("transformer_backward: dx", dx.rows(), dx.cols(), n, c);
  ensure_shape(cache.dcur, n, c);
  if (cfg.final_norm) {
    cache.dcur.setZero();
    NormParams<S>* g = p.norm_trainable ? &p.dnorm : nullptr;
    norm_backward(cfg.block.norm, p.norm, cache.norm, dy, cache.dcur, g);
  } else {
    cache.dcur = dy;
  }
  for (std::size_t l = nl; l-- > 0;) {
    ensure_shape(cache.dprev, n, c);
    cache.dprev.setZero();
    block_backward(cfg.block, p.blocks[l], cache.acts[l], cache.blocks[l], mem ? &mem->blocks[l] : nullptr,
                   cache.dcur, cache.dprev, actx, ws);
    cache.dcur.swap(cache.dprev);
  }
  dx += cache.dcur;
}

}  // namespace lvla
