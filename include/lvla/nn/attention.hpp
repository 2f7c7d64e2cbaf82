// Multi-head attention with an arbitrary boolean mask, a per-sample key padding mask, rotary
// positions (by index, or pi0's count of valid tokens) and "memory" tokens whose keys/values come from elsewhere (a prefix encoded earlier).
//
// Queries come from x (B*Tq, C). Keys/values are [memory ; x] per sample: Tm memory tokens
// (projected once by attention_memory_forward and reusable across calls: the prefix KV cache of
// pi0-style decoding) followed by the Tq tokens of x. The mask is (Tq, Tm + Tq). With the same
// inputs the result equals attention over the concatenated sequence (tested). Forward and exact
// backward; the backward also returns dL/d(memory keys, values) so gradients reach the memory.
#pragma once

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "lvla/core/lanes.hpp"
#include "lvla/nn/linear.hpp"
#include "lvla/nn/mask.hpp"
#include "lvla/nn/rotary.hpp"

namespace lvla {

struct AttentionConfig {
  Index dim = 0;         ///< model width C
  Index heads = 1;       ///< number of heads (C % heads == 0)
  bool rotary = true;    ///< rotary positions on q and k
  double rope_base = 10000.0;
  bool bias = false;     ///< biases on q/k/v/o
  /// Rotary positions count valid tokens only, as pi0 (openpi) does: token j of a sample's
  /// [memory ; x] sits at (number of valid tokens among 0..j) - 1 by key_valid, so padding
  /// takes no positions and a token's position does not depend on how much padding precedes
  /// it. Memory keys keep positions 0..Tm-1 (attention_memory_forward), which is the same for
  /// every valid memory token when the memory's padding is at its end (attention_forward
  /// checks it). false: token j at position j (padding counted), as older checkpoints.
  bool valid_positions = false;
  void validate(const char* who) const {
    LVLA_CHECK(dim > 0, who, ": attention dim must be > 0, got ", dim);
    LVLA_CHECK(heads > 0 && dim % heads == 0, who, ": dim ", dim, " must be divisible by heads ", heads);
    LVLA_CHECK(!rotary || (dim / heads) % 2 == 0, who, ": rotary needs an even head width, got ", dim / heads);
    LVLA_CHECK(!rotary || (std::isfinite(rope_base) && rope_base > 0.0), who,
               ": rotary needs a finite rope_base > 0 (the default: 10000), got ", rope_base);
  }
};

template <class S>
struct AttentionParams {
  Linear<S> q, k, v, o;  // each (C, C)
};

template <class S>
void attention_register(ParamStore<S>& store, const std::string& group, const std::string& name,
                        const AttentionConfig& cfg, AttentionParams<S>& p) {
  cfg.validate("attention_register");
  linear_register(store, group, name + ".q", cfg.dim, cfg.dim, cfg.bias, p.q);
  linear_register(store, group, name + ".k", cfg.dim, cfg.dim, cfg.bias, p.k);
  linear_register(store, group, name + ".v", cfg.dim, cfg.dim, cfg.bias, p.v);
  linear_register(store, group, name + ".o", cfg.dim, cfg.dim, cfg.bias, p.o);
}

template <class S>
void attention_init(AttentionParams<S>& p, Rng& rng) {
  linear_init(p.q.w, rng);
  linear_init(p.k.w, rng);
  linear_init(p.v.w, rng);
  linear_init(p.o.w, rng);
}

/// \brief Projected keys/values of memory tokens (rotary applied to keys at positions 0..Tm-1).
template <class S>
struct AttentionMemory {
  Mat<S> k, v;  // (B*Tm, C)
  Index tokens = 0;  // Tm per sample
};

template <class S>
struct AttentionMemoryCache {
  LinearCache<S> ck, cv;
  RotaryTable<S> rope;
};

template <class S>
struct AttentionCache {
  Index batch = 0, tq = 0, tm = 0;
  Mat<S> q;      // (B*Tq, C) queries after rotary
  Mat<S> kx, vx; // (B*Tq, C) self keys (after rotary) and values
  Mat<S> k, v;   // (B*Tk, C) concatenated [memory ; self] keys/values, Tk = Tm + Tq
  Mat<S> probs;  // (B*H*Tq, Tk) softmax probabilities
  Mat<S> ctx;    // (B*Tq, C) concatenated head outputs (input of o)
  LinearCache<S> cq, ck, cv, co;
  RotaryTable<S> rope;
  std::vector<Index> positions;  // (B*Tq) rotary position of each x row (valid_positions)
  bool per_row_positions = false;
  // scratch for backward
  Mat<S> dctx, dq, dk, dv, dkx, dvx;
  std::vector<Mat<S>> dscore;  // (Tq, Tk) per thread
};

namespace detail {
inline void attention_check_mask(const char* fn, const Mask* mask, const Mask* key_valid, Index batch,
                          Index tq, Index tk) {
  if (mask) check_shape(detail::cat(fn, ": mask").c_str(), mask->rows(), mask->cols(), tq, tk);
  if (key_valid)
    check_shape(detail::cat(fn, ": key_valid").c_str(), key_valid->rows(), key_valid->cols(), batch, tk);
}
}  // namespace detail

/// \brief Projects memory tokens m (B*Tm, C) into keys/values for later attention calls.
template <class S>
void attention_memory_forward(const AttentionConfig& cfg, const AttentionParams<S>& p,
                              const CRef<S>& m, Index batch, AttentionMemory<S>& mem,
                              AttentionMemoryCache<S>& cache, const AdapterContext<S>& actx,
                              GemmWorkspace<S>& ws) {
  cfg.validate("attention_memory_forward");
  check_cols("attention_memory_forward: m", m.cols(), cfg.dim);
  LVLA_CHECK(batch > 0 && m.rows() % batch == 0, "attention_memory_forward: ", m.rows(),
             " memory rows are not a multiple of batch ", batch);
  mem.tokens = m.rows() / batch;
  ensure_shape(mem.k, m.rows(), cfg.dim);
  ensure_shape(mem.v, m.rows(), cfg.dim);
  linear_forward(p.k, m, mem.k, cache.ck, actx, ws);
  linear_forward(p.v, m, mem.v, cache.cv, actx, ws);
  if (cfg.rotary && mem.tokens > 0) rotary_apply(mem.k, mem.tokens, cfg.heads, 0, cfg.rope_base, cache.rope);
}

/// \brief Backward of attention_memory_forward: dk, dv (B*Tm, C) are consumed (dk is rotated
/// back in place); adds dL/dm into *dm (if not null).
template <class S>
void attention_memory_backward(const AttentionConfig& cfg, const AttentionParams<S>& p,
                               const CRef<S>& m, Index batch, AttentionMemoryCache<S>& cache,
                               Mat<S>& dk, const Mat<S>& dv, NoDeduce<Mat<S>>* dm,
                               const AdapterContext<S>& actx, GemmWorkspace<S>& ws) {
  check_shape("attention_memory_backward: dk", dk.rows(), dk.cols(), m.rows(), cfg.dim);
  check_shape("attention_memory_backward: dv", dv.rows(), dv.cols(), m.rows(), cfg.dim);
  LVLA_CHECK(batch > 0 && m.rows() % batch == 0, "attention_memory_backward: ", m.rows(),
             " memory rows are not a multiple of batch ", batch);
  // forward: k = rotary(m Wk^T), v = m Wv^T
  if (cfg.rotary && dk.rows() > 0)
    rotary_apply(dk, m.rows() / batch, cfg.heads, 0, cfg.rope_base, cache.rope, true);
  linear_backward(p.k, m, dk, dm, cache.ck, actx, ws);
  linear_backward(p.v, m, dv, dm, cache.cv, actx, ws);
}

/// \brief y = Attention(x; memory) (B*Tq, C).
/// \param x          (B*Tq, C) query tokens (already normalised by the caller)
/// \param batch      B
/// \param mem        optional memory keys/values (B*Tm, C); null for plain self-attention
/// \param mask       optional (Tq, Tm+Tq) mask shared by all samples (null: full)
/// \param key_valid  optional (B, Tm+Tq) per-sample key validity (padding)
/// Query rows with no allowed key produce zero output.
template <class S>
void attention_forward(const AttentionConfig& cfg, const AttentionParams<S>& p, const CRef<S>& x,
                       Index batch, const NoDeduce<AttentionMemory<S>>* mem, const Mask* mask,
                       const Mask* key_valid, MRef<S> y, AttentionCache<S>& cache,
                       const AdapterContext<S>& actx, GemmWorkspace<S>& ws) {
  cfg.validate("attention_forward");
  const Index c = cfg.dim, h = cfg.heads, dh = c / h;
  check_cols("attention_forward: x", x.cols(), c);
  LVLA_CHECK(batch > 0 && x.rows() % batch == 0, "attention_forward: ", x.rows(),
             " rows are not a multiple of batch ", batch);
  const Index tq = x.rows() / batch;
  const Index tm = mem ? mem->tokens : 0;
  if (mem) {
    check_shape("attention_forward: memory keys", mem->k.rows(), mem->k.cols(), batch * tm, c);
    check_shape("attention_forward: memory values", mem->v.rows(), mem->v.cols(), batch * tm, c);
  }
  const Index tk = tm + tq;
  detail::attention_check_mask("attention_forward", mask, key_valid, batch, tq, tk);
  check_shape("attention_forward: y", y.rows(), y.cols(), x.rows(), c);
  cache.batch = batch;
  cache.tq = tq;
  cache.tm = tm;

  ensure_shape(cache.q, x.rows(), c);
  ensure_shape(cache.kx, x.rows(), c);
  ensure_shape(cache.vx, x.rows(), c);
  linear_forward(p.q, x, cache.q, cache.cq, actx, ws);
  linear_forward(p.k, x, cache.kx, cache.ck, actx, ws);
  linear_forward(p.v, x, cache.vx, cache.cv, actx, ws);
  cache.per_row_positions = cfg.rotary && cfg.valid_positions && key_valid != nullptr;
  if (cache.per_row_positions) {
    // pi0's positions: the count of valid tokens up to and including each one, minus one
    cache.positions.resize(static_cast<std::size_t>(batch * tq));
    for (Index b = 0; b < batch; ++b) {
      Index valid = 0;
      bool pad_seen = false;
      for (Index j = 0; j < tm; ++j) {
        const bool v = (*key_valid)(b, j) != 0;
        LVLA_CHECK(!(v && pad_seen), "attention_forward: with valid_positions the memory's padding must come at its ",
                   "end (its keys have positions 0..Tm-1); sample ", b, " has a valid memory token ", j,
                   " after a padded one");
        pad_seen = pad_seen || !v;
        valid += v ? 1 : 0;
      }
      for (Index i = 0; i < tq; ++i) {
        valid += (*key_valid)(b, tm + i) != 0 ? 1 : 0;
        cache.positions[static_cast<std::size_t>(b * tq + i)] = valid - 1;
      }
    }
    rotary_apply_at(cache.q, h, cache.positions, cfg.rope_base, cache.rope);
    rotary_apply_at(cache.kx, h, cache.positions, cfg.rope_base, cache.rope);
  } else if (cfg.rotary) {
    rotary_apply(cache.q, tq, h, tm, cfg.rope_base, cache.rope);
    rotary_apply(cache.kx, tq, h, tm, cfg.rope_base, cache.rope);
  }
  ensure_shape(cache.k, batch * tk, c);
  ensure_shape(cache.v, batch * tk, c);
  {
    const int copy_threads = loop_threads(batch, 2.0 * static_cast<double>(batch * tk * c));
#ifdef _OPENMP
#pragma omp parallel for num_threads(copy_threads) schedule(static) if (copy_threads > 1)
#endif
  for (Index b = 0; b < batch; ++b) {
    if (tm > 0) {
      cache.k.middleRows(b * tk, tm) = mem->k.middleRows(b * tm, tm);
      cache.v.middleRows(b * tk, tm) = mem->v.middleRows(b * tm, tm);
    }
    cache.k.middleRows(b * tk + tm, tq) = cache.kx.middleRows(b * tq, tq);
    cache.v.middleRows(b * tk + tm, tq) = cache.vx.middleRows(b * tq, tq);
  }
  }

  ensure_shape(cache.probs, batch * h * tq, tk);
  ensure_shape(cache.ctx, x.rows(), c);
  const S scale = S(1) / std::sqrt(S(dh));
  // the (sample, head) blocks are independent: split over the threads, each with its own
  // workspace (the bits do not depend on the split)
  const int threads = loop_threads(batch * h, 4.0 * static_cast<double>(batch * h) * tq * tk * dh);
  reserve_thread_workspaces(ws, threads);
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1)
#endif
  for (Index bh = 0; bh < batch * h; ++bh) {
    {
      const Index b = bh / h, hh = bh % h;
      GemmWorkspace<S>& ws_t = thread_workspace(ws, threads > 1 ? thread_index() : 0);
      auto qb = cache.q.block(b * tq, hh * dh, tq, dh);
      auto kb = cache.k.block(b * tk, hh * dh, tk, dh);
      auto vb = cache.v.block(b * tk, hh * dh, tk, dh);
      auto pb = cache.probs.middleRows((b * h + hh) * tq, tq);
      gemm(false, true, scale, qb, kb, S(0), pb, ws_t);  // scores = q k^T / sqrt(dh)
      // masked softmax over keys; masked entries are exactly 0
      const bool masked = mask != nullptr || key_valid != nullptr;
      for (Index i = 0; i < tq; ++i) {
        S mx = -std::numeric_limits<S>::infinity();
        bool any = false;
        for (Index j = 0; j < tk; ++j) {
          if (masked && !((!mask || (*mask)(i, j)) && (!key_valid || (*key_valid)(b, j)))) continue;
          mx = std::max(mx, pb(i, j));
          any = true;
        }
        if (!any) {
          pb.row(i).setZero();
          continue;
        }
        // exp and the sum through lanes_apply / lanes_sum: a row's bits do not depend on its
        // address (a sample's attention equals the lone sample's in any batch)
        S* row = &pb(i, 0);
        detail::lanes_apply<S>(tk, row, nullptr, nullptr,
                               [mx](const detail::LaneBlock<S>& v, const detail::LaneBlock<S>&,
                                    const detail::LaneBlock<S>&) -> detail::LaneBlock<S> { return (v - mx).exp(); });
        if (masked)
          for (Index j = 0; j < tk; ++j)
            if (!((!mask || (*mask)(i, j)) && (!key_valid || (*key_valid)(b, j)))) pb(i, j) = S(0);
        pb.row(i) /= detail::lanes_sum(row, tk);
      }
      auto ob = cache.ctx.block(b * tq, hh * dh, tq, dh);
      gemm(false, false, S(1), pb, vb, S(0), ob, ws_t);  // out = P v
    }
  }
  linear_forward(p.o, cache.ctx, y, cache.co, actx, ws);
}

/// \brief Backward of attention_forward. Adds dL/dx into *dx (if not null). When the forward
/// had memory and dmem_k / dmem_v are not null, they receive (overwrite) dL/d(memory k, v)
/// (B*Tm, C), to be passed to attention_memory_backward.
template <class S>
void attention_backward(const AttentionConfig& cfg, const AttentionParams<S>& p, const CRef<S>& x,
                        AttentionCache<S>& cache, const CRef<S>& dy, NoDeduce<Mat<S>>* dx,
                        NoDeduce<Mat<S>>* dmem_k, NoDeduce<Mat<S>>* dmem_v, const AdapterContext<S>& actx,
                        GemmWorkspace<S>& ws) {
  const Index c = cfg.dim, h = cfg.heads, dh = c / h;
  const Index batch = cache.batch, tq = cache.tq, tm = cache.tm, tk = tm + tq;
  check_shape("attention_backward: x", x.rows(), x.cols(), batch * tq, c);
  check_shape("attention_backward: dy", dy.rows(), dy.cols(), batch * tq, c);
  ensure_shape(cache.dctx, batch * tq, c);
  cache.dctx.setZero();
  // forward: y = o(ctx)
  linear_backward(p.o, cache.ctx, dy, &cache.dctx, cache.co, actx, ws);

  ensure_shape(cache.dq, batch * tq, c);
  ensure_shape(cache.dk, batch * tk, c);
  ensure_shape(cache.dv, batch * tk, c);
  const S scale = S(1) / std::sqrt(S(dh));
  const int threads = loop_threads(batch * h, 8.0 * static_cast<double>(batch * h) * tq * tk * dh);
  reserve_thread_workspaces(ws, threads);
  if (static_cast<int>(cache.dscore.size()) < threads) cache.dscore.resize(static_cast<std::size_t>(threads));
  for (Mat<S>& d : cache.dscore) ensure_shape(d, tq, tk);
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1)
#endif
  for (Index bh = 0; bh < batch * h; ++bh) {
    {
      const Index b = bh / h, hh = bh % h;
      const int t = threads > 1 ? thread_index() : 0;
      GemmWorkspace<S>& ws_t = thread_workspace(ws, t);
      Mat<S>& dscore = cache.dscore[static_cast<std::size_t>(t)];
      auto qb = cache.q.block(b * tq, hh * dh, tq, dh);
      auto kb = cache.k.block(b * tk, hh * dh, tk, dh);
      auto vb = cache.v.block(b * tk, hh * dh, tk, dh);
      auto pb = cache.probs.middleRows((b * h + hh) * tq, tq);
      auto dob = cache.dctx.block(b * tq, hh * dh, tq, dh);
      // forward: out = P v
      gemm(true, false, S(1), pb, dob, S(0), cache.dv.block(b * tk, hh * dh, tk, dh), ws_t);
      gemm(false, true, S(1), dob, vb, S(0), dscore, ws_t);  // dP = dout v^T
      // forward: P = softmax(scores)  ->  dscores = P * (dP - rowsum(dP * P))
      for (Index i = 0; i < tq; ++i) {
        S dot = S(0);
        for (Index j = 0; j < tk; ++j) dot += dscore(i, j) * pb(i, j);
        for (Index j = 0; j < tk; ++j) dscore(i, j) = pb(i, j) * (dscore(i, j) - dot);
      }
      // forward: scores = q k^T * scale
      gemm(false, false, scale, dscore, kb, S(0), cache.dq.block(b * tq, hh * dh, tq, dh), ws_t);
      gemm(true, false, scale, dscore, qb, S(0), cache.dk.block(b * tk, hh * dh, tk, dh), ws_t);
    }
  }
  ensure_shape(cache.dkx, batch * tq, c);
  ensure_shape(cache.dvx, batch * tq, c);
  if (dmem_k) ensure_shape(*dmem_k, batch * tm, c);
  if (dmem_v) ensure_shape(*dmem_v, batch * tm, c);
  for (Index b = 0; b < batch; ++b) {
    cache.dkx.middleRows(b * tq, tq) = cache.dk.middleRows(b * tk + tm, tq);
    cache.dvx.middleRows(b * tq, tq) = cache.dv.middleRows(b * tk + tm, tq);
    if (tm > 0 && dmem_k) dmem_k->middleRows(b * tm, tm) = cache.dk.middleRows(b * tk, tm);
    if (tm > 0 && dmem_v) dmem_v->middleRows(b * tm, tm) = cache.dv.middleRows(b * tk, tm);
  }
  if (cache.per_row_positions) {
    rotary_apply_at(cache.dq, h, cache.positions, cfg.rope_base, cache.rope, true);
    rotary_apply_at(cache.dkx, h, cache.positions, cfg.rope_base, cache.rope, true);
  } else if (cfg.rotary) {
    rotary_apply(cache.dq, tq, h, tm, cfg.rope_base, cache.rope, true);
    rotary_apply(cache.dkx, tq, h, tm, cfg.rope_base, cache.rope, true);
  }
  linear_backward(p.q, x, cache.dq, dx, cache.cq, actx, ws);
  linear_backward(p.k, x, cache.dkx, dx, cache.ck, actx, ws);
  linear_backward(p.v, x, cache.dvx, dx, cache.cv, actx, ws);
}

}  // namespace lvla
