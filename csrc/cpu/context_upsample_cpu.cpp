// Context (convex) upsampling on the CPU (docs/ops.md §5): each fine pixel (y, x) mixes the 3x3
// neighbourhood of its coarse pixel (y / f, x / f) with its own 9 weights. The backward saves
// nothing but the inputs: dW is the neighbourhood times the gradient, and each coarse pixel
// gathers from the 9 fine blocks that read it (fixed order, no atomics).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../context_upsample.h"
#include "row_buffers.h"

namespace igev_ext {
namespace {

// Calls row(b, y, neighbours, first, second) for every fine row y of batch b, in parallel over coarse rows.
// neighbours(k)[x] is D[b, y/f + k/3 - 1, x/f + k%3 - 1] (zero outside), what weight k of fine pixel (y, x) reads,
// as a contiguous row: the coarse row's three neighbour rows are expanded to fine columns once, with an f-wide zero
// margin at each end (a loop per element, with its divisions and bounds tests, made the op's fwd+bwd slower than
// the reference's on the CPU: benchmarks/NOTES.md). first and second are the thread's W-long scratch rows.
template <typename acc_t, typename scalar_t, typename Row>
void for_each_fine_row(const scalar_t* D, int64_t B, int64_t h, int64_t w, int64_t f, const Row& row) {
  const int64_t W = w * f, padded = W + 2 * f;
  at::parallel_for(0, B * h, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> expanded(3 * padded), first(W), second(W);  // expanded[r * padded + f + x]: row i + r - 1
    const auto neighbours = [&](int k) { return expanded.data() + (k / 3) * padded + f + (k % 3 - 1) * f; };
    for (int64_t bi = begin; bi < end; ++bi) {  // bi decodes to (b, coarse row i)
      const int64_t b = bi / h, i = bi % h;
      std::fill(expanded.begin(), expanded.end(), acc_t(0));
      for (int r = 0; r < 3; ++r) {
        const int64_t source = i + r - 1;
        if (source < 0 || source >= h) continue;
        for (int64_t j = 0; j < w; ++j)
          std::fill_n(expanded.data() + r * padded + f + j * f, f, static_cast<acc_t>(D[(b * h + source) * w + j]));
      }
      for (int64_t y = i * f; y < (i + 1) * f; ++y) row(b, y, neighbours, first.data(), second.data());
    }
  });
}

template <typename scalar_t>
void context_upsample_forward_cpu_kernel(const at::Tensor& disp_low, const at::Tensor& up_weights, int64_t f,
                                         at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = disp_low.size(0), h = disp_low.size(2), w = disp_low.size(3);
  const int64_t H = up_weights.size(2), W = up_weights.size(3), HW = H * W;
  const scalar_t* Wt = up_weights.const_data_ptr<scalar_t>();
  scalar_t* Y = out.mutable_data_ptr<scalar_t>();
  for_each_fine_row<acc_t>(disp_low.const_data_ptr<scalar_t>(), B, h, w, f,
                           [&](int64_t b, int64_t y, const auto& neighbours, acc_t* w_row, acc_t* sum) {
                             std::fill_n(sum, W, acc_t(0));
                             for (int k = 0; k < 9; ++k) {
                               cpu::load_rows(w_row, Wt + (b * 9 + k) * HW + y * W, 1, 0, W);
                               const acc_t* nb = neighbours(k);
                               for (int64_t x = 0; x < W; ++x) sum[x] += w_row[x] * nb[x];
                             }
                             cpu::store_rows(Y + (b * H + y) * W, sum, 1, 0, W);
                           });
}

// dW[b, k, y, x] = G[b, y, x] * D[b, y/f + k/3 - 1, x/f + k%3 - 1], a row at a time (for_each_fine_row);
// dD: each coarse pixel gathers from the 9 fine blocks that read it, its terms summed in one fixed order.
template <typename scalar_t>
void context_upsample_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& disp_low,
                                          const at::Tensor& up_weights, int64_t f, at::Tensor& grad_disp,
                                          at::Tensor& grad_weights) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = disp_low.size(0), h = disp_low.size(2), w = disp_low.size(3);
  const int64_t H = up_weights.size(2), W = up_weights.size(3), HW = H * W;
  const scalar_t* G = grad.const_data_ptr<scalar_t>();
  const scalar_t* Wt = up_weights.const_data_ptr<scalar_t>();
  scalar_t* GD = grad_disp.mutable_data_ptr<scalar_t>();
  scalar_t* GW = grad_weights.mutable_data_ptr<scalar_t>();
  for_each_fine_row<acc_t>(disp_low.const_data_ptr<scalar_t>(), B, h, w, f,
                           [&](int64_t b, int64_t y, const auto& neighbours, acc_t* g_row, acc_t* dw_row) {
                             cpu::load_rows(g_row, G + (b * H + y) * W, 1, 0, W);
                             for (int k = 0; k < 9; ++k) {
                               const acc_t* nb = neighbours(k);
                               for (int64_t x = 0; x < W; ++x) dw_row[x] = g_row[x] * nb[x];
                               cpu::store_rows(GW + (b * 9 + k) * HW + y * W, dw_row, 1, 0, W);
                             }
                           });
  // Coarse (i, j) is neighbour k of the fine block of coarse pixel (i - k/3 + 1, j - k%3 + 1). A coarse row's
  // sums run over its w columns at once: for each k, fine row y of that block row and column xo in the block, every
  // column adds its product term, so each sum takes its terms in the order (k, y, xo) of a loop per coarse pixel,
  // from products of whole fine rows (vectorised) instead of f-wide strided reads (benchmarks/NOTES.md).
  at::parallel_for(0, B * h, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> g_row(W), w_row(W), products(W), sums(w);
    for (int64_t bi = begin; bi < end; ++bi) {  // bi decodes to (b, coarse row i)
      const int64_t b = bi / h, i = bi % h;
      std::fill(sums.begin(), sums.end(), acc_t(0));
      for (int k = 0; k < 9; ++k) {
        const int64_t block_row = i - k / 3 + 1, shift = 1 - k % 3;  // column j reads block column j + shift
        if (block_row < 0 || block_row >= h) continue;
        const int64_t first = std::max<int64_t>(0, -shift), last = std::min<int64_t>(w, w - shift);
        for (int64_t y = block_row * f; y < (block_row + 1) * f; ++y) {
          cpu::load_rows(g_row.data(), G + (b * H + y) * W, 1, 0, W);
          cpu::load_rows(w_row.data(), Wt + (b * 9 + k) * HW + y * W, 1, 0, W);
          for (int64_t x = 0; x < W; ++x) products[x] = g_row[x] * w_row[x];
          for (int64_t xo = 0; xo < f; ++xo)
            for (int64_t j = first; j < last; ++j) sums[j] += products[(j + shift) * f + xo];
        }
      }
      cpu::store_rows(GD + bi * w, sums.data(), 1, 0, w);
    }
  });
}

at::Tensor context_upsample_forward_cpu(const at::Tensor& disp_low, const at::Tensor& up_weights) {
  const int64_t f = check_context_upsample(disp_low, up_weights);
  return context_upsample_forward_host(
      disp_low, up_weights, [&](const at::Tensor& d, const at::Tensor& wt, at::Tensor& out) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, d.scalar_type(), "context_upsample_forward_cpu",
                                        [&] { context_upsample_forward_cpu_kernel<scalar_t>(d, wt, f, out); });
      });
}

std::tuple<at::Tensor, at::Tensor> context_upsample_backward_cpu(const at::Tensor& grad, const at::Tensor& disp_low,
                                                                 const at::Tensor& up_weights) {
  const int64_t f = check_context_upsample(disp_low, up_weights);
  check_context_upsample_grad(grad, up_weights);
  return context_upsample_backward_host(
      grad, disp_low, up_weights,
      [&](const at::Tensor& g, const at::Tensor& d, const at::Tensor& wt, at::Tensor& grad_disp,
          at::Tensor& grad_weights) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, d.scalar_type(), "context_upsample_backward_cpu",
                                        [&] {
                                          context_upsample_backward_cpu_kernel<scalar_t>(g, d, wt, f, grad_disp,
                                                                                         grad_weights);
                                        });
      });
}

}  // namespace

TORCH_LIBRARY_FRAGMENT(igev_ext, m) { define_context_upsample_schemas(m); }

TORCH_LIBRARY_IMPL(igev_ext, CPU, m) {
  m.impl("context_upsample", &context_upsample_forward_cpu);
  m.impl("context_upsample_backward", &context_upsample_backward_cpu);
}

}  // namespace igev_ext
