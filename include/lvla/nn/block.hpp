// The pre-norm transformer block and a stack of them with a final norm:
//   h = x + Attn(norm1(x); memory),  y = h + MLP(norm2(h)).
// Memory tokens (a prefix encoded earlier) are normalised by the block's norm1 and projected by
// its k/v projections (block_memory_forward), so a decoder can attend to a cached prefix; at
// inference the projected memory is computed once and reused for every denoising step.
#pragma once

#include <string>
#include <vector>

#include "lvla/nn/attention.hpp"
#include "lvla/nn/mlp.hpp"
#include "lvla/nn/norm.hpp"

namespace lvla {

struct BlockConfig {
  Index dim = 0;
  Index heads = 1;
  Index mlp_hidden = 0;
  MlpKind mlp = MlpKind::GeGLU;
  NormConfig norm{};
  bool rotary = true;
  double rope_base = 10000.0;
  bool bias = false;
  bool valid_positions = false;  ///< AttentionConfig::valid_positions (pi0's rotary positions)
  AttentionConfig attention() const { return AttentionConfig{dim, heads, rotary, rope_base, bias, valid_positions}; }
  MlpConfig mlp_config() const { return MlpConfig{dim, mlp_hidden, dim, mlp, bias}; }
  void validate(const char* who) const {
    attention().validate(who);
    mlp_config().validate(who);
  }
};

template <class S>
struct BlockParams {
  NormParams<S> norm1, norm2;                  // values
  mutable NormParams<S> dnorm1, dnorm2;        // gradient views into the store (see Linear::dw)
  bool norms_trainable = true;
  AttentionParams<S> attn;
  MlpParams<S> mlp;
};

template <class S>
struct BlockMemory {
  Mat<S> normed;  // (B*Tm, C) norm1(memory)
  NormCache<S> norm;
  AttentionMemory<S> kv;
  AttentionMemoryCache<S> cache;
  Mat<S> dk, dv, dnormed;
};

template <class S>
struct BlockCache {
  Mat<S> n1, h, n2, mlp_out, attn_out;  // (N, C)
  NormCache<S> norm1, norm2;
  AttentionCache<S> attn;
  MlpCache<S> mlp;
  Mat<S> dh, dn1, dn2;
};

template <class S>
void block_register(ParamStore<S>& store, const std::string& group, const std::string& name,
                    const BlockConfig& cfg, BlockParams<S>& p) {
  cfg.validate("block_register");
  norm_register(store, group, name + ".norm1", cfg.dim, cfg.norm, p.norm1, &p.dnorm1);
  attention_register(store, group, name + ".attn", cfg.attention(), p.attn);
  norm_register(store, group, name + ".norm2", cfg.dim, cfg.norm, p.norm2, &p.dnorm2);
  mlp_register(store, group, name + ".mlp", cfg.mlp_config(), p.mlp);
}

template <class S>
void block_init(const BlockConfig& cfg, BlockParams<S>& p, Rng& rng) {
  norm_init(p.norm1);
  norm_init(p.norm2);
  attention_init(p.attn, rng);
  mlp_init(cfg.mlp_config(), p.mlp, rng);
}

/// \brief Sets the trainable flag of every linear and norm in the block.
template <class S>
void block_set_trainable(BlockParams<S>& p, bool trainable) {
  p.norms_trainable = trainable;
  for (Linear<S>* l : {&p.attn.q, &p.attn.k, &p.attn.v, &p.attn.o, &p.mlp.up, &p.mlp.gate, &p.mlp.down})
    l->trainable = trainable;
}

/// \brief Normalises and projects memory tokens m (B*Tm, C) for this block.
template <class S>
void block_memory_forward(const BlockConfig& cfg, const BlockParams<S>& p, const CRef<S>& m,
                          Index batch, BlockMemory<S>& mem, const AdapterContext<S>& actx,
                          GemmWorkspace<S>& ws) {
  ensure_shape(mem.normed, m.rows(), m.cols());
  norm_forward(cfg.norm, p.norm1, m, mem.normed, mem.norm);
  attention_memory_forward(cfg.attention(), p.attn, mem.normed, batch, mem.kv, mem.cache, actx, ws);
}

/// \brief Backward of block_memory_forward from dL/d(memory k, v) in mem.dk, mem.dv; adds
/// dL/dm into *dm (if not null).
template <class S>
void block_memory_backward(const BlockConfig& cfg, const BlockParams<S>& p, Index batch,
                           BlockMemory<S>& mem, NoDeduce<Mat<S>>* dm, const AdapterContext<S>& actx,
                           GemmWorkspace<S>& ws) {
  NormParams<S>* g = p.norms_trainable ? &p.dnorm1 : nullptr;
  const bool need_dnormed = dm != nullptr || g != nullptr;  // else only k/v parameters learn
  if (need_dnormed) {
    ensure_shape(mem.dnormed, mem.normed.rows(), mem.normed.cols());
    mem.dnormed.setZero();
  }
  attention_memory_backward(cfg.attention(), p.attn, mem.normed, batch, mem.cache, mem.dk, mem.dv,
                            need_dnormed ? &mem.dnormed : nullptr, actx, ws);
  if (dm) {
    norm_backward(cfg.norm, p.norm1, mem.norm, mem.dnormed, *dm, g);
  } else if (g) {
    Mat<S> scratch = Mat<S>::Zero(mem.dnormed.rows(), mem.dnormed.cols());
    norm_backward(cfg.norm, p.norm1, mem.norm, mem.dnormed, scratch, g);
  }
}

/// \brief y = block(x; memory).  x, y (B*T, C); y sized by the caller.
template <class S>
void block_forward(const BlockConfig& cfg, const BlockParams<S>& p, const CRef<S>& x, Index batch,
                   const NoDeduce<BlockMemory<S>>* mem, const Mask* mask, const Mask* key_valid, MRef<S> y,
                   BlockCache<S>& cache, const AdapterContext<S>& actx, GemmWorkspace<S>& ws) {
  cfg.validate("block_forward");
  check_cols("block_forward: x", x.cols(), cfg.dim);
  check_shape("block_forward: y", y.rows(), y.cols(), x.rows(), cfg.dim);
  const Index n = x.rows(), c = cfg.dim;
  ensure_shape(cache.n1, n, c);
  ensure_shape(cache.attn_out, n, c);
  ensure_shape(cache.h, n, c);
  ensure_shape(cache.n2, n, c);
  ensure_shape(cache.mlp_out, n, c);
  norm_forward(cfg.norm, p.norm1, x, cache.n1, cache.norm1);
  attention_forward(cfg.attention(), p.attn, cache.n1, batch, mem ? &mem->kv : nullptr, mask,
                    key_valid, cache.attn_out, cache.attn, actx, ws);
  cache.h = x + cache.attn_out;
  norm_forward(cfg.norm, p.norm2, cache.h, cache.n2, cache.norm2);
  mlp_forward(cfg.mlp_config(), p.mlp, cache.n2, cache.mlp_out, cache.mlp, actx, ws);
  y = cache.h + cache.mlp_out;
}

/// \brief Backward of block_forward: adds dL/dx into dx; when `mem` is given, writes
/// dL/d(memory k, v) into mem->dk, mem->dv for block_memory_backward.
template <class S>
void block_backward(const BlockConfig& cfg, const BlockParams<S>& p, const CRef<S>& x,
                    BlockCache<S>& cache, NoDeduce<BlockMemory<S>>* mem, const CRef<S>& dy, MRef<S> dx,
                    const AdapterContext<S>& actx, GemmWorkspace<S>& ws) {
  const Index n = x.rows(), c = cfg.dim;
  check_shape("block_backward: dy", dy.rows(), dy.cols(), n, c);
  check_shape("block_backward: dx", dx.rows(), dx.cols(), n, c);
  NormParams<S>* g1 = p.norms_trainable ? &p.dnorm1 : nullptr;
  NormParams<S>* g2 = p.norms_trainable ? &p.dnorm2 : nullptr;
  // forward: y = h + mlp(norm2(h))
  ensure_shape(cache.dh, n, c);
  cache.dh = dy;
  ensure_shape(cache.dn2, n, c);
  cache.dn2.setZero();
  mlp_backward(cfg.mlp_config(), p.mlp, cache.n2, cache.mlp, dy, &cache.dn2, actx, ws);
  norm_backward(cfg.norm, p.norm2, cache.norm2, cache.dn2, cache.dh, g2);
  // forward: h = x + attn(norm1(x))
  dx += cache.dh;
  ensure_shape(cache.dn1, n, c);
  cache.dn1.setZero();
  attention_backward(cfg.attention(), p.attn, cache.n1, cache.attn, cache.dh, &cache.dn1,
                     mem ? &mem->dk : nullptr, mem ? &mem->dv : nullptr, actx, ws);
  norm_backward(cfg.norm, p.norm1, cache.norm1, cache.dn1, dx, g1);
}

}  // namespace lvla
