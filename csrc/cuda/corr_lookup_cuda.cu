// corr_lookup on CUDA (docs/ops.md §4): the host entries (checks, guard, stream, dispatch and launch) of its
// kernels in geometry_lookup_kernels.cuh.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "../corr_lookup.h"
#include "geometry_lookup_kernels.cuh"
#include "grid_stride.cuh"
#include "lookup_iterations.cuh"

namespace igev_ext {
namespace {

inline CorrStrides corr_strides(const at::Tensor& corr) {
  return {corr.stride(0), corr.stride(1), corr.stride(2), corr.stride(3)};
}

inline CorrShape corr_shape(const at::Tensor& corr) { return {corr.size(0), corr.size(1), corr.size(2), corr.size(3)}; }

at::Tensor corr_lookup_forward_cuda(const at::Tensor& corr, const at::Tensor& disp, int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return lookup_forward_host(
      corr, corr_lookup_shape(corr, levels, radius), disp, [&](const at::Tensor& x, at::Tensor& out) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_forward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          corr_lookup_forward_cuda_kernel<scalar_t, acc_t>
              <<<corr_forward_grid(corr_shape(corr)), kElementThreads, 0, stream>>>(
              corr.const_data_ptr<scalar_t>(), corr_strides(corr), corr_shape(corr), x.const_data_ptr<acc_t>(), levels,
              radius, out.mutable_data_ptr<acc_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

at::Tensor corr_lookup_backward_cuda(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                     int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  check_lookup_grad("corr_lookup_backward", grad, corr_lookup_shape(corr, levels, radius));
  TORCH_CHECK(corr.numel() == 0 || disp.numel() < (int64_t(1) << 31),
              "corr_lookup_backward: at most 2^31 - 1 pixels, got ", disp.sizes());
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return corr_lookup_backward_host(
      grad, corr, disp, [&](const at::Tensor& g, const at::Tensor& x, at::Tensor& grad_corr) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_backward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          LookupIterations<acc_t> lookup{{g.const_data_ptr<acc_t>()}, {x.const_data_ptr<acc_t>()}, 1};
          corr_lookup_backward_cuda_kernel<scalar_t, acc_t, false>
              <<<corr_backward_grid(corr_shape(corr)), kCorrGradThreads, 0, stream>>>(
                  lookup, corr_shape(corr), levels, radius, grad_corr.mutable_data_ptr<scalar_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

void corr_lookup_backward_accumulate_cuda(at::Tensor& grad_corr, at::TensorList grads, at::TensorList disps,
                                          int64_t levels, int64_t radius) {
  check_corr_accumulation(grad_corr, grads, disps, levels, radius);
  TORCH_CHECK(grad_corr.numel() == 0 || disps[0].numel() < (int64_t(1) << 31),
              "corr_lookup_backward_accumulate: at most 2^31 - 1 pixels, got ", disps[0].sizes());
  const c10::cuda::CUDAGuard device_guard(disps[0].device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  corr_lookup_backward_accumulate_host(
      grad_corr, grads, disps, [&](const std::vector<at::Tensor>& gs, const std::vector<at::Tensor>& xs) {
        AT_DISPATCH_FLOATING_TYPES(grad_corr.scalar_type(), "corr_lookup_backward_accumulate_cuda", [&] {
          // a launch per kMaxLookupIterations lookups, each adding to the sums of the launches before it
          for (size_t first = 0; first < gs.size(); first += kMaxLookupIterations) {
            const auto lookups = lookup_iterations<scalar_t>(gs, xs, first);
            corr_lookup_backward_cuda_kernel<scalar_t, scalar_t, true>
                <<<corr_backward_grid(corr_shape(grad_corr)), kCorrGradThreads, 0, stream>>>(
                    lookups, corr_shape(grad_corr), levels, radius, grad_corr.mutable_data_ptr<scalar_t>());
            C10_CUDA_KERNEL_LAUNCH_CHECK();
          }
        });
      });
}

at::Tensor corr_lookup_disp_backward_cuda(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                          int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return lookup_disp_backward_host(
      corr, grad, disp, [&](const at::Tensor& g, const at::Tensor& x, at::Tensor& grad_disp) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_disp_backward_cuda",
                                        [&] {
          using acc_t = at::opmath_type<scalar_t>;
          corr_lookup_disp_backward_cuda_kernel<scalar_t, acc_t>
              <<<element_blocks(x.numel()), kElementThreads, 0, stream>>>(
              g.const_data_ptr<acc_t>(), corr.const_data_ptr<scalar_t>(), corr_strides(corr), corr_shape(corr),
              x.const_data_ptr<acc_t>(), levels, radius, grad_disp.mutable_data_ptr<acc_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("corr_lookup", &corr_lookup_forward_cuda);
  m.impl("corr_lookup_backward", &corr_lookup_backward_cuda);
  m.impl("corr_lookup_backward_accumulate", &corr_lookup_backward_accumulate_cuda);
  m.impl("corr_lookup_disp_backward", &corr_lookup_disp_backward_cuda);
}

}  // namespace igev_ext
