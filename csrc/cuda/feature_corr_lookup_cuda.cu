// Correlation lookup with the all-pairs correlation computed on the fly from the features, on CUDA
// (docs/ops.md §4): the host entries of the kernels in feature_corr_lookup_kernels.cuh.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "../feature_corr_lookup.h"
#include "feature_corr_lookup_kernels.cuh"
#include "grid_stride.cuh"

namespace igev_ext {
namespace {

inline FeatureStrides feature_strides(const at::Tensor& t) {
  return {t.stride(0), t.stride(1), t.stride(2), t.stride(3)};
}

inline FeatureShape feature_shape(const at::Tensor& left, const at::Tensor& right) {
  return {left.size(0), left.size(1), left.size(2), left.size(3), right.size(3)};
}

at::Tensor feature_corr_lookup_forward_cuda(const at::Tensor& left, const at::Tensor& right, const at::Tensor& disp,
                                            int64_t levels, int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return lookup_forward_host(
      left, feature_corr_lookup_shape(left, levels, radius), disp, [&](const at::Tensor& x, at::Tensor& out) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(),
                                        "feature_corr_lookup_forward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          feature_corr_lookup_forward_cuda_kernel<scalar_t, acc_t>
              <<<element_blocks(x.numel()), kElementThreads, 0, stream>>>(
                  left.const_data_ptr<scalar_t>(), right.const_data_ptr<scalar_t>(), feature_strides(left),
                  feature_strides(right), feature_shape(left, right), x.const_data_ptr<acc_t>(), levels, radius,
                  out.mutable_data_ptr<acc_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

std::tuple<at::Tensor, at::Tensor> feature_corr_lookup_backward_cuda(const at::Tensor& grad, const at::Tensor& left,
                                                                     const at::Tensor& right, const at::Tensor& disp,
                                                                     int64_t levels, int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  check_lookup_grad("feature_corr_lookup_backward", grad, feature_corr_lookup_shape(left, levels, radius));
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return feature_corr_lookup_backward_host(
      grad, left, right, disp,
      [&](const at::Tensor& g, const at::Tensor& x, at::Tensor& grad_left, at::Tensor& grad_right) {
        const auto n = feature_shape(left, right);
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(),
                                        "feature_corr_lookup_backward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          feature_corr_lookup_backward_left_cuda_kernel<scalar_t, acc_t>
              <<<pixel_grid(n.H * n.W, n.C, n.B), kElementThreads, 0, stream>>>(
                  g.const_data_ptr<acc_t>(), right.const_data_ptr<scalar_t>(), feature_strides(right), n,
                  x.const_data_ptr<acc_t>(), levels, radius, grad_left.mutable_data_ptr<scalar_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
          const auto kernel = feature_corr_lookup_backward_right_cuda_kernel<scalar_t, acc_t>;
          const size_t bytes = row_sort_bytes<acc_t>(levels, n.W, n.W2, taps(radius));
          int device_limit = 0;
          C10_CUDA_CHECK(
              cudaDeviceGetAttribute(&device_limit, cudaDevAttrMaxSharedMemoryPerBlockOptin, disp.get_device()));
          TORCH_CHECK(bytes <= static_cast<size_t>(device_limit), "feature_corr_lookup_backward: a row of W = ", n.W,
                      ", W2 = ", n.W2, " at ", levels, " levels needs ", bytes,
                      " bytes of shared memory, the device has ", device_limit,
                      "; use the stored correlation (corr_lookup) for rows this wide");
          if (bytes > 48 * 1024)
            C10_CUDA_CHECK(cudaFuncSetAttribute(kernel, cudaFuncAttributeMaxDynamicSharedMemorySize, bytes));
          kernel<<<feature_corr_right_grid(n), kRightThreads, bytes, stream>>>(
              g.const_data_ptr<acc_t>(), left.const_data_ptr<scalar_t>(), feature_strides(left), n,
              x.const_data_ptr<acc_t>(), levels, radius, grad_right.mutable_data_ptr<scalar_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

at::Tensor feature_corr_lookup_disp_backward_cuda(const at::Tensor& grad, const at::Tensor& left,
                                                  const at::Tensor& right, const at::Tensor& disp, int64_t levels,
                                                  int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return lookup_disp_backward_host(
      left, grad, disp, [&](const at::Tensor& g, const at::Tensor& x, at::Tensor& grad_disp) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(),
                                        "feature_corr_lookup_disp_backward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          feature_corr_lookup_disp_backward_cuda_kernel<scalar_t, acc_t>
              <<<element_blocks(x.numel()), kElementThreads, 0, stream>>>(
                  g.const_data_ptr<acc_t>(), left.const_data_ptr<scalar_t>(), right.const_data_ptr<scalar_t>(),
                  feature_strides(left), feature_strides(right), feature_shape(left, right), x.const_data_ptr<acc_t>(),
                  levels, radius, grad_disp.mutable_data_ptr<acc_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("feature_corr_lookup", &feature_corr_lookup_forward_cuda);
  m.impl("feature_corr_lookup_backward", &feature_corr_lookup_backward_cuda);
  m.impl("feature_corr_lookup_disp_backward", &feature_corr_lookup_disp_backward_cuda);
}

}  // namespace igev_ext
