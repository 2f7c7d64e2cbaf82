// The prefix encoder E_pre of the policy (paper section 3) and the per-batch prefix of a training
// step: image patches (+ learned positions) and instruction words through the bidirectional
// prefix transformer give h_pre (T_pre, C); the gate's context is the mean of the frozen
// backbone's h_pre over the valid tokens PolicyConfig::gate_pool selects; cached-prefix replay
// samples bring their own h_pre. Member definitions of VlaPolicy.
#pragma once

#include <cstdint>
#include <vector>

#include "lvla/policy/vla_policy.hpp"

namespace lvla {

template <class S>
void VlaPolicy<S>::encode_prefix(const std::vector<const std::uint8_t*>& images, const std::vector<const TextTokens*>& texts,
    Mat<S>& h, Mask& valid, TransformerCache<S>& cache, PolicyWorkspace<S>& ws,
    bool bypass) const {
  const Index n = static_cast<Index>(images.size());
  LVLA_CHECK(n > 0 && static_cast<Index>(texts.size()) == n, "VlaPolicy::encode_prefix: need as many texts (",
             texts.size(), ") as images (", images.size(), "), at least one");
  const Index tp = cfg_.prefix_tokens(), ti = cfg_.image_tokens(), c = cfg_.width;
  const Index per_cam = ti / cfg_.cameras, side = cfg_.image_size, pf = cfg_.patch_features();
  ensure_shape(ws.patches, n * ti, pf);
  for (Index b = 0; b < n; ++b) {
    LVLA_CHECK(images[static_cast<std::size_t>(b)] != nullptr, "VlaPolicy::encode_prefix: image of sample ", b, " is null");
    for (Index k = 0; k < cfg_.cameras; ++k)
      patchify<S>(images[static_cast<std::size_t>(b)] + k * side * side * 3, side, side, 3, cfg_.patch,
                  ws.patches.middleRows(b * ti + k * per_cam, per_cam));
  }
  ensure_shape(ws.img_tok, n * ti, c);
  AdapterContext<S> none;
  linear_forward(patch_embed_, ws.patches, ws.img_tok, ws.c_patch, none, ws.gemm);
  ensure_shape(ws.x_pre, n * tp, c);
  ws.ids.assign(static_cast<std::size_t>(n * cfg_.max_text_tokens), 0);
  valid.resize(n, tp);
  for (Index b = 0; b < n; ++b) {
    LVLA_CHECK(texts[static_cast<std::size_t>(b)] != nullptr, "VlaPolicy::encode_prefix: text of sample ", b, " is null");
    const TextTokens& t = *texts[static_cast<std::size_t>(b)];
    LVLA_CHECK(static_cast<Index>(t.ids.size()) == cfg_.max_text_tokens && t.valid.size() == t.ids.size(),
               "VlaPolicy::encode_prefix: text of sample ", b, " has ", t.ids.size(), " tokens, expected ",
               cfg_.max_text_tokens, " (use encode_text)");
    for (Index i = 0; i < cfg_.max_text_tokens; ++i) {
      ws.ids[static_cast<std::size_t>(b * cfg_.max_text_tokens + i)] = t.ids[static_cast<std::size_t>(i)];
      valid(b, ti + i) = t.valid[static_cast<std::size_t>(i)];
    }
    for (Index i = 0; i < ti; ++i) valid(b, i) = 1;
    ws.x_pre.middleRows(b * tp, ti) = ws.img_tok.middleRows(b * ti, ti) + patch_pos_;
  }
  ensure_shape(ws.text_tok, n * cfg_.max_text_tokens, c);
  embedding_forward(tok_emb_, ws.ids, ws.text_tok);
  for (Index b = 0; b < n; ++b)
    ws.x_pre.middleRows(b * tp + ti, cfg_.max_text_tokens) = ws.text_tok.middleRows(b * cfg_.max_text_tokens, cfg_.max_text_tokens);
  ensure_shape(h, n * tp, c);
  AdapterContext<S> actx = ws.actx_prefix;
  actx.bypass = bypass || !cfg_.adapt_prefix;
  transformer_forward(prefix_cfg_, prefix_, ws.x_pre, n, nullptr, nullptr, &valid, h, cache, actx, ws.gemm);
}

template <class S>
void VlaPolicy<S>::pool_context(const Mat<S>& h, const Mask& valid, Mat<S>& out) const {
  const Index tp = cfg_.prefix_tokens(), n = valid.rows();
  const Index first = cfg_.gate_pool == GatePool::Text ? cfg_.image_tokens() : 0;
  check_shape("VlaPolicy::pool_context: h", h.rows(), h.cols(), n * tp, cfg_.width);
  check_cols("VlaPolicy::pool_context: valid", valid.cols(), tp);
  ensure_shape(out, n, cfg_.width);
  for (Index b = 0; b < n; ++b) {
    out.row(b).setZero();
    S count = 0;
    for (Index i = first; i < tp; ++i)
      if (valid(b, i)) {
        out.row(b) += h.row(b * tp + i);
        count += 1;
      }
    out.row(b) /= std::max(count, S(1));
  }
}

template <class S>
Vec<S> VlaPolicy<S>::gate_context(const std::uint8_t* images, const TextTokens& text, PolicyWorkspace<S>& ws) const {
  Mask m;
  Mat<S> ctx;
  encode_prefix({images}, {&text}, ws.h_frozen, m, ws.frozen_cache, ws, true);
  pool_context(ws.h_frozen, m, ctx);
  return ctx.row(0).transpose();
}

template <class S>
void VlaPolicy<S>::make_prefix_cache(const std::uint8_t* images, const TextTokens& text, Mat<S>& h_pre,
    std::vector<unsigned char>& valid, Vec<S>& context, PolicyWorkspace<S>& ws) const {
  Mask m;
  Mat<S> ctx;
  encode_prefix({images}, {&text}, ws.h_frozen, m, ws.frozen_cache, ws, true);
  pool_context(ws.h_frozen, m, ctx);
  context = ctx.row(0).transpose();
  if (cfg_.adapt_prefix && adapters_) {
    // the adapted prefix of the current model (what replay decodes against)
    ws.context = ctx;
    ws.actx_prefix = context_actx(ws, 1, false);
    adapters_->forward_begin(ws.actx_prefix, ws.adapters);
    encode_prefix({images}, {&text}, h_pre, m, ws.prefix_cache, ws, false);
  } else {
    h_pre = ws.h_frozen;
  }
  valid.assign(m.data(), m.data() + m.size());
}

template <class S>
void VlaPolicy<S>::prepare_prefix(const std::vector<PolicySample<S>>& batch, PolicyWorkspace<S>& ws) const {
  const Index b = static_cast<Index>(batch.size()), tp = cfg_.prefix_tokens(), c = cfg_.width;
  const Index tk = tp + cfg_.suffix_tokens();
  ws.batch = b;
  ws.sampling = 0;  // a forward replaces any prepared sampling (begin_sampling sets it again)
  ws.raw_index.clear();
  ws.replay.assign(static_cast<std::size_t>(b), 0);
  std::vector<const std::uint8_t*> imgs;
  std::vector<const TextTokens*> texts;
  bool contexts_given = true;  // every raw sample brings its frozen gate context
  for (Index i = 0; i < b; ++i) {
    const PolicySample<S>& s = batch[static_cast<std::size_t>(i)];
    ws.replay[static_cast<std::size_t>(i)] = s.replay ? 1 : 0;
    LVLA_CHECK((s.images != nullptr) != (s.h_pre != nullptr), "VlaPolicy: sample ", i,
               " must have either raw images or a cached prefix (h_pre), not both or neither");
    if (s.images) {
      ws.raw_index.push_back(i);
      imgs.push_back(s.images);
      texts.push_back(&s.text);
      if (s.context) check_shape("VlaPolicy: given context of raw sample", s.context->size(), 1, c, 1);
      else contexts_given = false;
    } else {
      check_shape("VlaPolicy: cached h_pre", s.h_pre->rows(), s.h_pre->cols(), tp, c);
      LVLA_CHECK(s.prefix_valid && static_cast<Index>(s.prefix_valid->size()) == tp && s.context &&
                     s.context->size() == c,
                 "VlaPolicy: cached sample ", i, " needs prefix_valid (", tp, ") and context (", c, ")");
    }
  }
  ws.raw = static_cast<Index>(ws.raw_index.size());
  ensure_shape(ws.h_pre, b * tp, c);
  ensure_shape(ws.context, b, c);
  ws.key_valid.resize(b, tk);
  ws.key_valid.setOnes();
  Mat<S> raw_context;
  const bool adapted_prefix = cfg_.adapt_prefix && adapters_;
  const bool grad_prefix = ws.raw > 0 && (adapted_prefix || backbone_trainable_);
  // The frozen pass gives the gate context (adapters bypassed) and, when nothing in the prefix
  // learns, h_pre itself; it is skipped when the prefix learns and no gate reads a context, or
  // every raw sample brings its context (the backbone is frozen: the same numbers).
  const bool frozen_pass = ws.raw > 0 && (!grad_prefix || (gated() && (!contexts_given || backbone_trainable_)));
  if (frozen_pass) {
    encode_prefix(imgs, texts, ws.h_frozen, ws.raw_valid, ws.frozen_cache, ws, true);
    pool_context(ws.h_frozen, ws.raw_valid, raw_context);
    for (Index r = 0; r < ws.raw; ++r) ws.context.row(ws.raw_index[static_cast<std::size_t>(r)]) = raw_context.row(r);
  } else {
    for (Index r = 0; r < ws.raw; ++r) {
      const Index i = ws.raw_index[static_cast<std::size_t>(r)];
      const Vec<S>* given = batch[static_cast<std::size_t>(i)].context;
      if (gated() && given) ws.context.row(i) = given->transpose();
      else ws.context.row(i).setZero();
    }
  }
  for (Index i = 0; i < b; ++i) {
    const PolicySample<S>& s = batch[static_cast<std::size_t>(i)];
    if (s.h_pre) {
      ws.h_pre.middleRows(i * tp, tp) = *s.h_pre;
      ws.context.row(i) = s.context->transpose();
      for (Index j = 0; j < tp; ++j) ws.key_valid(i, j) = (*s.prefix_valid)[static_cast<std::size_t>(j)];
    }
  }
  ws.actx_dec = context_actx(ws, b, true);
  if (adapters_) adapters_->forward_begin(ws.actx_dec, ws.adapters);
  if (grad_prefix) {
    // prefix pass with gradients: adapted prefixes need all B rows for the gate
    if (adapted_prefix && ws.raw < b) {
      std::vector<const std::uint8_t*> all_imgs(static_cast<std::size_t>(b), imgs[0]);
      std::vector<const TextTokens*> all_texts(static_cast<std::size_t>(b), texts[0]);
      for (Index r = 0; r < ws.raw; ++r) {
        all_imgs[static_cast<std::size_t>(ws.raw_index[static_cast<std::size_t>(r)])] = imgs[static_cast<std::size_t>(r)];
        all_texts[static_cast<std::size_t>(ws.raw_index[static_cast<std::size_t>(r)])] = texts[static_cast<std::size_t>(r)];
      }
      imgs.swap(all_imgs);
      texts.swap(all_texts);
      ws.prefix_rows_all = true;
    } else {
      ws.prefix_rows_all = false;
    }
    ws.actx_prefix = ws.actx_dec;
    encode_prefix(imgs, texts, ws.h_raw, ws.raw_valid, ws.prefix_cache, ws, false);
    const Index n = static_cast<Index>(imgs.size());
    for (Index r = 0; r < ws.raw; ++r) {
      const Index i = ws.raw_index[static_cast<std::size_t>(r)];
      const Index src = n == b ? i : r;
      ws.h_pre.middleRows(i * tp, tp) = ws.h_raw.middleRows(src * tp, tp);
      for (Index j = 0; j < tp; ++j) ws.key_valid(i, j) = ws.raw_valid(src, j);
    }
  } else if (ws.raw > 0) {
    for (Index r = 0; r < ws.raw; ++r) {
      const Index i = ws.raw_index[static_cast<std::size_t>(r)];
      ws.h_pre.middleRows(i * tp, tp) = ws.h_frozen.middleRows(r * tp, tp);
      for (Index j = 0; j < tp; ++j) ws.key_valid(i, j) = ws.raw_valid(r, j);
    }
  }
  // decoder memory: per-layer keys/values of h_pre (computed once per batch / per action chunk)
  transformer_memory_forward(decoder_cfg_, decoder_, ws.h_pre, b, ws.mem, ws.actx_dec, ws.gemm);
}

template <class S>
void VlaPolicy<S>::backward_prefix(PolicyWorkspace<S>& ws) const {
  const Index b = ws.batch, tp = cfg_.prefix_tokens(), c = cfg_.width, ti = cfg_.image_tokens();
  const Index n = ws.prefix_rows_all ? b : ws.raw;
  Mat<S> dh = Mat<S>::Zero(n * tp, c);
  for (Index r = 0; r < ws.raw; ++r) {
    const Index i = ws.raw_index[static_cast<std::size_t>(r)];
    dh.middleRows((ws.prefix_rows_all ? i : r) * tp, tp) = ws.d_h_pre.middleRows(i * tp, tp);
  }
  ensure_shape(ws.dx_pre, n * tp, c);
  ws.dx_pre.setZero();
  AdapterContext<S> actx = ws.actx_prefix;
  actx.bypass = !cfg_.adapt_prefix;
  transformer_backward(prefix_cfg_, prefix_, ws.prefix_cache, nullptr, dh, ws.dx_pre, actx, ws.gemm);
  if (!backbone_trainable_) return;
  // forward: x_pre = [patch_embed(patches) + patch_pos ; token_embed(ids)]
  const Index l = cfg_.max_text_tokens;
  Mat<S> d_img(n * ti, c), d_txt(n * l, c);
  for (Index r = 0; r < n; ++r) {
    d_img.middleRows(r * ti, ti) = ws.dx_pre.middleRows(r * tp, ti);
    d_txt.middleRows(r * l, l) = ws.dx_pre.middleRows(r * tp + ti, l);
    dpatch_pos_ += ws.dx_pre.middleRows(r * tp, ti);
  }
  AdapterContext<S> none;
  linear_backward(patch_embed_, ws.patches, d_img, nullptr, ws.c_patch, none, ws.gemm);
  embedding_backward(ws.ids, d_txt, dtok_emb_);
}

}  // namespace lvla
