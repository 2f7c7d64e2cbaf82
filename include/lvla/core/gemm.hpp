// Allocation-free matrix products for the hot paths of lvla.
//
// Eigen's `C.noalias() = A * B` allocates its packing workspace on the heap for every product
// whose panels exceed EIGEN_STACK_ALLOCATION_LIMIT (128 KiB), which for 256-wide layers measured
// 4-6x slower than the arithmetic. lvla::gemm runs Eigen's own GEBP kernel through a blocking
// object whose packing buffers live in a reusable GemmWorkspace, so once a workspace has seen a
// shape, products of that shape touch no allocator. Rows are padded to whole groups of the
// kernel, so a row's result does not depend on how many rows the product has.
#pragma once

#include <Eigen/Core>

#include <algorithm>
#include <memory>
#include <vector>

#include "lvla/core/tensor.hpp"
#include "lvla/core/threads.hpp"

namespace lvla {

namespace detail {

/// Eigen level-3 blocking whose packed panels point into buffers that only ever grow.
template <class S>
class ReusableBlocking : public Eigen::internal::level3_blocking<S, S> {
 public:
  /// Sets block sizes for a row-major (rows x cols) result with inner dimension depth.
  void prepare(Index rows, Index cols, Index depth) {
    // As Eigen's gemm_blocking_space does for a row-major destination: the product is run
    // transposed, so mc follows the columns and nc the rows.
    Index kc = depth, mc = cols, nc = rows;
    Eigen::internal::computeProductBlockingSizes<S, S, 1>(kc, mc, nc, Index(1));
    this->m_kc = kc;
    this->m_mc = mc;
    this->m_nc = nc;
    grow(block_a_, mc * kc);
    grow(block_b_, kc * nc);
    this->m_blockA = block_a_.data();
    this->m_blockB = block_b_.data();
  }

 private:
  using Buffer = Eigen::Matrix<S, Eigen::Dynamic, 1>;
  static void grow(Buffer& b, Index n) {
    if (b.size() < n) b.resize(n);
  }
  Buffer block_a_;  // packed lhs panel (mc * kc)
  Buffer block_b_;  // packed rhs panel (kc * nc)
};

}  // namespace detail

/// \brief Scratch memory for lvla::gemm. One per thread; reuse it across calls.
template <class S>
struct GemmWorkspace {
  detail::ReusableBlocking<S> blocking;
  std::vector<detail::ReusableBlocking<S>> thread_blocking;  ///< one per thread of a split product
  std::vector<std::unique_ptr<GemmWorkspace>> per_thread;     ///< for loops split over threads (thread_workspace)
  /// op(A) and C padded to a whole number of the kernel's row groups (see gemm); grow only.
  Eigen::Matrix<S, Eigen::Dynamic, 1> pad_a, pad_c;
};

/// \brief The workspace thread `t` of a loop split over `threads` threads uses: `ws` itself
/// for thread 0, one of its own for each other. Call reserve_thread_workspaces(ws, threads)
/// before the loop (it allocates; this does not).
template <class S>
GemmWorkspace<S>& thread_workspace(GemmWorkspace<S>& ws, int t) {
  return t == 0 ? ws : *ws.per_thread[static_cast<std::size_t>(t - 1)];
}
template <class S>
void reserve_thread_workspaces(GemmWorkspace<S>& ws, int threads) {
  while (static_cast<int>(ws.per_thread.size()) < threads - 1) ws.per_thread.push_back(std::make_unique<GemmWorkspace<S>>());
}

/// \brief Rows of C that Eigen's GEBP kernel computes together (its nr for a row-major result).
/// A row in a full group gets the same bits whatever the other rows are; a row of a last,
/// partial group goes through another loop of the kernel and would not. lvla::gemm therefore
/// pads C to whole groups, so every row of a product is computed as a row of a full group.
template <class S>
constexpr Index gemm_row_group() {
  return static_cast<Index>(Eigen::internal::gebp_traits<S, S>::nr);
}

/// \brief C = beta * C + alpha * op(A) * op(B) for row-major matrices, with no heap allocation
/// once `ws` has seen products of this size.
///
/// \param trans_a  op(A) = A^T when true; op(A) is (m, k)
/// \param trans_b  op(B) = B^T when true; op(B) is (k, n)
/// \param c        (m, n), already sized; must not alias A or B
///
/// Batch invariance: row i of C has the same bits whatever the other rows of op(A) are (see
/// gemm_row_group), which is what makes a batched act() equal the lone one.
///
/// Performance: single-threaded Eigen GEBP kernel, the same code as Eigen's own matrix product
/// (the same results when m is a multiple of gemm_row_group()), without its per-product
/// workspace allocation.
template <class S, class DerivedA, class DerivedB, class DerivedC>
void gemm(bool trans_a, bool trans_b, S alpha, const Eigen::MatrixBase<DerivedA>& a,
          const Eigen::MatrixBase<DerivedB>& b, S beta, Eigen::MatrixBase<DerivedC>& c,
          GemmWorkspace<S>& ws) {
  static_assert(int(DerivedA::Flags) & Eigen::RowMajorBit, "lvla::gemm: A must be row-major");
  static_assert(int(DerivedB::Flags) & Eigen::RowMajorBit, "lvla::gemm: B must be row-major");
  static_assert(int(DerivedC::Flags) & Eigen::RowMajorBit, "lvla::gemm: C must be row-major");
  const Index m = trans_a ? a.cols() : a.rows();
  const Index k = trans_a ? a.rows() : a.cols();
  const Index kb = trans_b ? b.cols() : b.rows();
  const Index n = trans_b ? b.rows() : b.cols();
  if (k != kb)
    throw Error(detail::cat("gemm: inner dimensions differ: op(A) is (", m, ", ", k,
                            "), op(B) is (", kb, ", ", n, ")"));
  check_shape("gemm: C", c.rows(), c.cols(), m, n);
  if (m == 0 || n == 0) return;
  if (k == 0 || alpha == S(0)) {
    if (beta == S(0))
      c.derived().setZero();
    else if (beta != S(1))
      c.derived() *= beta;
    return;
  }

  const S* pa = a.derived().data();
  const S* pb = b.derived().data();
  S* pc = c.derived().data();
  Index lda = a.derived().outerStride();
  const Index ldb = b.derived().outerStride();
  Index ldc = c.derived().outerStride();
  // Batch invariance: the rows of C are padded with zero rows of op(A) to whole row groups of
  // the kernel, so that each row's bits do not depend on how many rows the product has (a lone
  // observation and the same observation in a batch get the same result). Costs a copy of
  // op(A) and C when m is not a multiple of gemm_row_group() (about (1/n + 1/k) of the product).
  constexpr Index group = gemm_row_group<S>();
  const Index m_pad = (m + group - 1) / group * group;
  bool trans_a_run = trans_a;
  if (m_pad != m) {
    if (ws.pad_a.size() < m_pad * k) ws.pad_a.resize(m_pad * k);
    if (ws.pad_c.size() < m_pad * n) ws.pad_c.resize(m_pad * n);
    Eigen::Map<Mat<S>> pad_a(ws.pad_a.data(), m_pad, k), pad_c(ws.pad_c.data(), m_pad, n);
    if (trans_a)
      pad_a.topRows(m) = a.transpose();
    else
      pad_a.topRows(m) = a;
    pad_a.bottomRows(m_pad - m).setZero();
    if (beta == S(0))
      pad_c.setZero();
    else {
      pad_c.topRows(m) = beta * c;
      pad_c.bottomRows(m_pad - m).setZero();
    }
    pa = ws.pad_a.data();
    lda = k;
    pc = ws.pad_c.data();
    ldc = n;
    trans_a_run = false;
  }
  constexpr int R = Eigen::RowMajor, C = Eigen::ColMajor;
  using Eigen::internal::general_matrix_matrix_product;
  // rows [r0, r0 + rows) of the product with `blocking`
  const bool padded = m_pad != m;
  auto run_rows = [&](Index r0, Index rows, detail::ReusableBlocking<S>& blocking) {
    if (!padded && beta != S(1)) {
      // beta on this thread's rows of C (the kernel accumulates into C); padded C has it already
      Eigen::Map<Mat<S>, 0, Eigen::OuterStride<>> rows_c(pc + r0 * ldc, rows, n, Eigen::OuterStride<>(ldc));
      if (beta == S(0))
        rows_c.setZero();
      else
        rows_c *= beta;
    }
    blocking.prepare(rows, n, k);
    // op(A) of a row-major A is row-major with stride lda; A^T is column-major with stride lda.
    const S* a0 = trans_a_run ? pa + r0 : pa + r0 * lda;
    S* c0 = pc + r0 * ldc;
    if (!trans_a_run && !trans_b)
      general_matrix_matrix_product<Index, S, R, false, S, R, false, R, 1>::run(
          rows, n, k, a0, lda, pb, ldb, c0, 1, ldc, alpha, blocking, nullptr);
    else if (!trans_a_run && trans_b)
      general_matrix_matrix_product<Index, S, R, false, S, C, false, R, 1>::run(
          rows, n, k, a0, lda, pb, ldb, c0, 1, ldc, alpha, blocking, nullptr);
    else if (trans_a_run && !trans_b)
      general_matrix_matrix_product<Index, S, C, false, S, R, false, R, 1>::run(
          rows, n, k, a0, lda, pb, ldb, c0, 1, ldc, alpha, blocking, nullptr);
    else
      general_matrix_matrix_product<Index, S, C, false, S, C, false, R, 1>::run(
          rows, n, k, a0, lda, pb, ldb, c0, 1, ldc, alpha, blocking, nullptr);
  };
  // Threads (set_num_threads) take whole row groups each: a row's bits do not depend on the
  // other rows, so the result is the same for any thread count. Products below ~0.5 MFLOP stay
  // on this thread (each thread packs op(B) again, which small products do not repay).
  const Index row_groups = m_pad / group;
  int threads = num_threads();
  if (threads > 1 && (row_groups < 2 || 2.0 * static_cast<double>(m_pad) * n * k <
                                           detail::parallel_min_flops().load(std::memory_order_relaxed)))
    threads = 1;
  if (threads > row_groups) threads = static_cast<int>(row_groups);
  if (threads <= 1) {
    run_rows(0, m_pad, ws.blocking);
  } else {
    if (static_cast<int>(ws.thread_blocking.size()) < threads) ws.thread_blocking.resize(static_cast<std::size_t>(threads));
    const Index per = (row_groups + threads - 1) / threads * group;
#ifdef _OPENMP
#pragma omp parallel for num_threads(threads) schedule(static)
#endif
    for (int t = 0; t < threads; ++t) {
      const Index r0 = t * per, r1 = std::min(m_pad, r0 + per);
      if (r0 < r1) run_rows(r0, r1 - r0, ws.thread_blocking[static_cast<std::size_t>(t)]);
    }
  }
  if (padded) c.derived() = Eigen::Map<const Mat<S>>(ws.pad_c.data(), m_pad, n).topRows(m);
}

/// rvalue overload so callers can pass `m.topRows(n)` or a Map directly as C.
template <class S, class DerivedA, class DerivedB, class DerivedC>
void gemm(bool trans_a, bool trans_b, S alpha, const Eigen::MatrixBase<DerivedA>& a,
          const Eigen::MatrixBase<DerivedB>& b, S beta, Eigen::MatrixBase<DerivedC>&& c,
          GemmWorkspace<S>& ws) {
  gemm(trans_a, trans_b, alpha, a, b, beta, c, ws);
}

}  // namespace lvla
