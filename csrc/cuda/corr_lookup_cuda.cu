// corr_lookup on CUDA (docs/ops.md §4): the host entries (checks, guard, stream, dispatch and launch) of its
// kernels in geometry_lookup_kernels.cuh.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "../corr_lookup.h"
#include "../output_tensor.h"
#include "geometry_lookup_kernels.cuh"
#include "grid_stride.cuh"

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
  auto out = empty_output(corr_lookup_shape(corr, levels, radius), corr.options().dtype(lookup_dtype(corr)));
  if (out.numel() == 0) return out;
  const auto x = disp.to(lookup_dtype(corr)).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_forward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    corr_lookup_forward_cuda_kernel<scalar_t, acc_t>
        <<<corr_forward_grid(corr_shape(corr), levels, radius), kElementThreads, 0, stream>>>(
        corr.const_data_ptr<scalar_t>(), corr_strides(corr), corr_shape(corr), x.const_data_ptr<acc_t>(), levels,
        radius, out.mutable_data_ptr<acc_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return out;
}

at::Tensor corr_lookup_backward_cuda(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                     int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  check_lookup_grad("corr_lookup_backward", grad, corr_lookup_shape(corr, levels, radius));
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  auto grad_corr = empty_output(corr.sizes(), corr.options());
  if (grad_corr.numel() == 0) return grad_corr;
  TORCH_CHECK(disp.numel() < (int64_t(1) << 31), "corr_lookup_backward: at most 2^31 - 1 pixels (a block each), got ",
              disp.sizes());
  const auto x = disp.to(lookup_dtype(corr)).contiguous();
  const auto g = grad.to(lookup_dtype(corr)).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_backward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    corr_lookup_backward_cuda_kernel<scalar_t, acc_t, false>
        <<<corr_backward_grid(corr_shape(corr)), kCorrGradThreads, 0, stream>>>(
            g.const_data_ptr<acc_t>(), corr_shape(corr), x.const_data_ptr<acc_t>(), levels, radius,
            grad_corr.mutable_data_ptr<scalar_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return grad_corr;
}

void corr_lookup_backward_accumulate_cuda(at::Tensor& grad_corr, const at::Tensor& grad, const at::Tensor& disp,
                                          int64_t levels, int64_t radius) {
  check_corr_accumulation(grad_corr, grad, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  if (grad_corr.numel() == 0) return;
  TORCH_CHECK(disp.numel() < (int64_t(1) << 31),
              "corr_lookup_backward_accumulate: at most 2^31 - 1 pixels (a block each), got ", disp.sizes());
  const auto x = disp.to(grad_corr.scalar_type()).contiguous();
  const auto g = grad.to(grad_corr.scalar_type()).contiguous();
  AT_DISPATCH_FLOATING_TYPES(grad_corr.scalar_type(), "corr_lookup_backward_accumulate_cuda", [&] {
    corr_lookup_backward_cuda_kernel<scalar_t, scalar_t, true>
        <<<corr_backward_grid(corr_shape(grad_corr)), kCorrGradThreads, 0, stream>>>(
            g.const_data_ptr<scalar_t>(), corr_shape(grad_corr), x.const_data_ptr<scalar_t>(), levels, radius,
            grad_corr.mutable_data_ptr<scalar_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

at::Tensor corr_lookup_disp_backward_cuda(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                          int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  const auto dtype = lookup_dtype(corr);
  auto grad_disp = empty_output(disp.sizes(), disp.options().dtype(dtype));
  if (grad_disp.numel() == 0) return grad_disp.to(disp.scalar_type());
  const auto x = disp.to(dtype).contiguous();
  const auto g = grad.to(dtype).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_disp_backward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    corr_lookup_disp_backward_cuda_kernel<scalar_t, acc_t><<<element_blocks(x.numel()), kElementThreads, 0, stream>>>(
        g.const_data_ptr<acc_t>(), corr.const_data_ptr<scalar_t>(), corr_strides(corr), corr_shape(corr),
        x.const_data_ptr<acc_t>(), levels, radius, grad_disp.mutable_data_ptr<acc_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return grad_disp.to(disp.scalar_type());
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("corr_lookup", &corr_lookup_forward_cuda);
  m.impl("corr_lookup_backward", &corr_lookup_backward_cuda);
  m.impl("corr_lookup_backward_accumulate", &corr_lookup_backward_accumulate_cuda);
  m.impl("corr_lookup_disp_backward", &corr_lookup_disp_backward_cuda);
}

}  // namespace igev_ext
