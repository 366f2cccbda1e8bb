// Context (convex) upsampling on the CPU (docs/ops.md §5): each fine pixel (y, x) mixes the 3x3
// neighbourhood of its coarse pixel (y / f, x / f) with its own 9 weights. The backward saves
// nothing but the inputs: dW is the neighbourhood times the gradient, and each coarse pixel
// gathers from the 9 fine blocks that read it (fixed order, no atomics).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include "../context_upsample.h"

namespace igev_ext {
namespace {

// The coarse value a fine pixel's weight k reads: D[i + k/3 - 1, j + k%3 - 1], 0 outside.
template <typename scalar_t, typename acc_t>
inline acc_t neighbour(const scalar_t* D, int64_t h, int64_t w, int64_t i, int64_t j, int k) {
  const int64_t y = i + k / 3 - 1, x = j + k % 3 - 1;
  return (y < 0 || y >= h || x < 0 || x >= w) ? acc_t(0) : static_cast<acc_t>(D[y * w + x]);
}

template <typename scalar_t>
void context_upsample_forward_cpu_kernel(const at::Tensor& disp_low, const at::Tensor& up_weights, int64_t f,
                                         at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = disp_low.size(0), h = disp_low.size(2), w = disp_low.size(3);
  const int64_t H = up_weights.size(2), W = up_weights.size(3), HW = H * W;
  const scalar_t* D = disp_low.const_data_ptr<scalar_t>();
  const scalar_t* Wt = up_weights.const_data_ptr<scalar_t>();
  scalar_t* Y = out.mutable_data_ptr<scalar_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    for (int64_t by = begin; by < end; ++by) {  // by decodes to (b, y)
      const int64_t b = by / H, y = by % H;
      const scalar_t* coarse = D + b * h * w;
      const scalar_t* weights = Wt + b * 9 * HW + y * W;  // weight k of (y, x) at weights[k * HW + x]
      for (int64_t x = 0; x < W; ++x) {
        acc_t sum = acc_t(0);
        for (int k = 0; k < 9; ++k)
          sum += static_cast<acc_t>(weights[k * HW + x]) * neighbour<scalar_t, acc_t>(coarse, h, w, y / f, x / f, k);
        Y[by * W + x] = static_cast<scalar_t>(sum);
      }
    }
  });
}

template <typename scalar_t>
void context_upsample_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& disp_low,
                                          const at::Tensor& up_weights, int64_t f, at::Tensor& grad_disp,
                                          at::Tensor& grad_weights) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = disp_low.size(0), h = disp_low.size(2), w = disp_low.size(3);
  const int64_t H = up_weights.size(2), W = up_weights.size(3), HW = H * W;
  const scalar_t* G = grad.const_data_ptr<scalar_t>();
  const scalar_t* D = disp_low.const_data_ptr<scalar_t>();
  const scalar_t* Wt = up_weights.const_data_ptr<scalar_t>();
  scalar_t* GD = grad_disp.mutable_data_ptr<scalar_t>();
  scalar_t* GW = grad_weights.mutable_data_ptr<scalar_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    for (int64_t by = begin; by < end; ++by) {
      const int64_t b = by / H, y = by % H;
      const scalar_t* coarse = D + b * h * w;
      for (int k = 0; k < 9; ++k)
        for (int64_t x = 0; x < W; ++x)
          GW[(b * 9 + k) * HW + y * W + x] = static_cast<scalar_t>(
              static_cast<acc_t>(G[by * W + x]) * neighbour<scalar_t, acc_t>(coarse, h, w, y / f, x / f, k));
    }
  });
  // Coarse (i, j) is neighbour k of the fine block of coarse pixel (i - k/3 + 1, j - k%3 + 1).
  at::parallel_for(0, B * h, 1, [&](int64_t begin, int64_t end) {
    for (int64_t bi = begin; bi < end; ++bi) {
      const int64_t b = bi / h, i = bi % h;
      for (int64_t j = 0; j < w; ++j) {
        acc_t sum = acc_t(0);
        for (int k = 0; k < 9; ++k) {
          const int64_t bi0 = i - k / 3 + 1, bj0 = j - k % 3 + 1;
          if (bi0 < 0 || bi0 >= h || bj0 < 0 || bj0 >= w) continue;
          for (int64_t y = bi0 * f; y < (bi0 + 1) * f; ++y)
            for (int64_t x = bj0 * f; x < (bj0 + 1) * f; ++x)
              sum += static_cast<acc_t>(G[(b * H + y) * W + x]) *
                     static_cast<acc_t>(Wt[(b * 9 + k) * HW + y * W + x]);
        }
        GD[bi * w + j] = static_cast<scalar_t>(sum);
      }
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
