// Context (convex) upsampling on CUDA (docs/ops.md §5), host entries; the kernels are in
// context_upsample_kernels.cuh.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "../context_upsample.h"
#include "context_upsample_kernels.cuh"
#include "grid_stride.cuh"

namespace igev_ext {
namespace {

UpsampleShape upsample_shape(const at::Tensor& disp_low, const at::Tensor& up_weights, int64_t f) {
  return {disp_low.size(0), disp_low.size(2), disp_low.size(3), up_weights.size(2), up_weights.size(3), f};
}

at::Tensor context_upsample_forward_cuda(const at::Tensor& disp_low, const at::Tensor& up_weights) {
  const int64_t f = check_context_upsample(disp_low, up_weights);
  const c10::cuda::CUDAGuard device_guard(disp_low.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return context_upsample_forward_host(
      disp_low, up_weights, [&](const at::Tensor& d, const at::Tensor& wt, at::Tensor& out) {
        const auto n = upsample_shape(d, wt, f);
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, d.scalar_type(), "context_upsample_forward_cuda",
                                        [&] {
          context_upsample_forward_cuda_kernel<scalar_t, at::opmath_type<scalar_t>>
              <<<upsample_forward_grid(n), kElementThreads, 0, stream>>>(
                  d.const_data_ptr<scalar_t>(), wt.const_data_ptr<scalar_t>(), n, out.mutable_data_ptr<scalar_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

std::tuple<at::Tensor, at::Tensor> context_upsample_backward_cuda(const at::Tensor& grad, const at::Tensor& disp_low,
                                                                  const at::Tensor& up_weights) {
  const int64_t f = check_context_upsample(disp_low, up_weights);
  check_context_upsample_grad(grad, up_weights);
  const c10::cuda::CUDAGuard device_guard(disp_low.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return context_upsample_backward_host(
      grad, disp_low, up_weights,
      [&](const at::Tensor& g, const at::Tensor& d, const at::Tensor& wt, at::Tensor& grad_disp,
          at::Tensor& grad_weights) {
        const auto n = upsample_shape(d, wt, f);
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, d.scalar_type(), "context_upsample_backward_cuda",
                                        [&] {
          using acc_t = at::opmath_type<scalar_t>;
          context_upsample_backward_weights_cuda_kernel<scalar_t, acc_t>
              <<<upsample_weights_grid(n), kElementThreads, 0, stream>>>(
                  g.const_data_ptr<scalar_t>(), d.const_data_ptr<scalar_t>(), n,
                  grad_weights.mutable_data_ptr<scalar_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
          context_upsample_backward_disp_cuda_kernel<scalar_t, acc_t>
              <<<upsample_disp_grid(n), kElementThreads, 0, stream>>>(
                  g.const_data_ptr<scalar_t>(), wt.const_data_ptr<scalar_t>(), n,
                  grad_disp.mutable_data_ptr<scalar_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("context_upsample", &context_upsample_forward_cuda);
  m.impl("context_upsample_backward", &context_upsample_backward_cuda);
}

}  // namespace igev_ext
