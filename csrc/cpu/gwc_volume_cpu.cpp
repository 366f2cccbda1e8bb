// Group-wise correlation volume on the CPU (docs/ops.md §1).
//
// Work is split over image rows (b, h): a row's features are converted once to
// the accumulation type (fp32 for fp16/bf16), then every output line is a sum of
// contiguous multiply-accumulates along w, so the inner loop vectorises and the
// reduction order is fixed (deterministic, no atomics).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../gwc_volume.h"
#include "row_buffers.h"
#include "vectorized_loops.h"

namespace igev_ext {
namespace {

template <typename scalar_t>
void gwc_volume_forward_cpu_kernel(const at::Tensor& left, const at::Tensor& right, at::Tensor& volume,
                            int64_t max_disp, int64_t num_groups) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3);
  const int64_t D = max_disp, G = num_groups, Cg = C / G;
  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(Cg);
  const scalar_t* L = left.const_data_ptr<scalar_t>();
  const scalar_t* R = right.const_data_ptr<scalar_t>();
  scalar_t* V = volume.mutable_data_ptr<scalar_t>();

  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> lrow(C * W), rrow(C * W), acc(W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      // Feature (b, c, h, :) starts at ((b*C + c)*H + h)*W.
      cpu::load_rows(lrow.data(), L + (b * C * H + h) * W, C, H * W, W);
      cpu::load_rows(rrow.data(), R + (b * C * H + h) * W, C, H * W, W);
      for (int64_t g = 0; g < G; ++g) {
        for (int64_t d = 0; d < D; ++d) {
          // Output line (b, g, d, h, :) starts at (((b*G + g)*D + d)*H + h)*W.
          scalar_t* out = V + (((b * G + g) * D + d) * H + h) * W;
          const int64_t n = std::max<int64_t>(W - d, 0);  // pixels w >= d
          std::fill(acc.begin(), acc.begin() + n, acc_t(0));
          for (int64_t c = g * Cg; c < (g + 1) * Cg; ++c)
            cpu::multiply_accumulate(acc.data(), lrow.data() + c * W + d, rrow.data() + c * W, n);
          const int64_t zeros = W - n;
          for (int64_t w = 0; w < zeros; ++w) out[w] = scalar_t(0);
          for (int64_t i = 0; i < n; ++i) out[zeros + i] = static_cast<scalar_t>(acc[i] * inv_cg);
        }
      }
    }
  });
}

template <typename scalar_t>
void gwc_volume_backward_cpu_kernel(const at::Tensor& grad_volume, const at::Tensor& left, const at::Tensor& right,
                                    at::Tensor& grad_left, at::Tensor& grad_right, int64_t max_disp,
                                    int64_t num_groups) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3);
  const int64_t D = max_disp, G = num_groups, Cg = C / G;
  const int64_t Dv = std::min(D, W);  // slices d >= W are all zero and carry no gradient
  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(Cg);
  const scalar_t* GV = grad_volume.const_data_ptr<scalar_t>();
  const scalar_t* L = left.const_data_ptr<scalar_t>();
  const scalar_t* R = right.const_data_ptr<scalar_t>();
  scalar_t* GL = grad_left.mutable_data_ptr<scalar_t>();
  scalar_t* GR = grad_right.mutable_data_ptr<scalar_t>();

  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> lrow(Cg * W), rrow(Cg * W), grow(Dv * W), dl(W), dr(W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      for (int64_t g = 0; g < G; ++g) {
        const int64_t feature_row = ((b * C + g * Cg) * H + h) * W;  // (b, g*Cg, h, 0)
        cpu::load_rows(lrow.data(), L + feature_row, Cg, H * W, W);
        cpu::load_rows(rrow.data(), R + feature_row, Cg, H * W, W);
        cpu::load_rows(grow.data(), GV + (((b * G + g) * D) * H + h) * W, Dv, H * W, W);  // (b, g, d, h, :)
        for (int64_t c = 0; c < Cg; ++c) {
          std::fill(dl.begin(), dl.end(), acc_t(0));
          std::fill(dr.begin(), dr.end(), acc_t(0));
          const acc_t* lc = lrow.data() + c * W;
          const acc_t* rc = rrow.data() + c * W;
          for (int64_t d = 0; d < Dv; ++d) {
            const acc_t* gd = grow.data() + d * W;
            // dL[w] += gV[d][w] * R[w-d] and dR[w'] += gV[d][w'+d] * L[w'+d] for w = w'+d < W.
            cpu::multiply_accumulate(dl.data() + d, gd + d, rc, W - d);
            cpu::multiply_accumulate(dr.data(), gd + d, lc + d, W - d);
          }
          scalar_t* gl = GL + feature_row + c * H * W;
          scalar_t* gr = GR + feature_row + c * H * W;
          for (int64_t w = 0; w < W; ++w) {
            gl[w] = static_cast<scalar_t>(dl[w] * inv_cg);
            gr[w] = static_cast<scalar_t>(dr[w] * inv_cg);
          }
        }
      }
    }
  });
}

at::Tensor gwc_volume_forward_cpu(const at::Tensor& left, const at::Tensor& right, int64_t max_disp, int64_t num_groups) {
  check_gwc_volume_inputs(left, right, max_disp, num_groups);
  TORCH_CHECK(left.device().is_cpu(), "gwc_volume (CPU kernel): inputs must be CPU tensors, got ", left.device());
  return feature_volume_forward_host(
      gwc_volume_shape(left, max_disp, num_groups), left, right,
      [&](const at::Tensor& l, const at::Tensor& r, at::Tensor& volume) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_forward_cpu", [&] {
          gwc_volume_forward_cpu_kernel<scalar_t>(l, r, volume, max_disp, num_groups);
        });
      });
}

std::tuple<at::Tensor, at::Tensor> gwc_volume_backward_cpu(const at::Tensor& grad_volume, const at::Tensor& left,
                                                           const at::Tensor& right, int64_t max_disp,
                                                           int64_t num_groups) {
  check_gwc_volume_inputs(left, right, max_disp, num_groups);
  check_gwc_volume_grad(grad_volume, left, max_disp, num_groups);
  return gwc_volume_backward_host(
      grad_volume, left, right,
      [&](const at::Tensor& g, const at::Tensor& l, const at::Tensor& r, at::Tensor& grad_left,
          at::Tensor& grad_right) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_backward_cpu", [&] {
          gwc_volume_backward_cpu_kernel<scalar_t>(g, l, r, grad_left, grad_right, max_disp, num_groups);
        });
      });
}

}  // namespace

TORCH_LIBRARY_FRAGMENT(igev_ext, m) { define_gwc_volume_schemas(m); }

TORCH_LIBRARY_IMPL(igev_ext, CPU, m) {
  m.impl("gwc_volume", &gwc_volume_forward_cpu);
  m.impl("gwc_volume_backward", &gwc_volume_backward_cpu);
}

}  // namespace igev_ext
