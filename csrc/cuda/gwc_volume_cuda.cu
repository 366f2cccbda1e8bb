// Group-wise correlation volume on CUDA (docs/ops.md §1): the host entries of the kernels in
// gwc_volume_kernels.cuh.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "../gwc_volume.h"
#include "correlation_gather_launch.cuh"
#include "grid_check.h"
#include "gwc_volume_kernels.cuh"
#include "staging.cuh"

namespace igev_ext {
namespace {

at::Tensor gwc_volume_forward_cuda(const at::Tensor& left, const at::Tensor& right, int64_t max_disp,
                                   int64_t num_groups) {
  check_gwc_volume_inputs(left, right, max_disp, num_groups);
  TORCH_CHECK(left.is_cuda(), "gwc_volume (CUDA kernel): inputs must be CUDA tensors, got ", left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return feature_volume_forward_host(
      gwc_volume_shape(left, max_disp, num_groups), left, right,
      [&](const at::Tensor& l, const at::Tensor& r, at::Tensor& volume) {
        const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
        const TileGrid grid = gwc_forward_grid(B, num_groups, H, W);
        check_cuda_grid(grid, "gwc_volume");
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_forward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          const GwcVolumeForwardParams<scalar_t, acc_t> params{
              l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(), volume.mutable_data_ptr<scalar_t>(), C, H,
              W, max_disp, num_groups, acc_t(1) / static_cast<acc_t>(C / num_groups)};
          const bool vector4 = W % 4 == 0 && aligned4(params.left, l.element_size()) &&
                               aligned4(params.right, r.element_size()) &&
                               aligned4(params.volume, volume.element_size());
          const bool pairs8 = W % 8 == 0 && aligned4(params.volume, 2 * volume.element_size());
          dispatch_row_layout<scalar_t>(vector4, pairs8, [&](auto layout) {
            gwc_volume_forward_cuda_kernel<scalar_t, acc_t, decltype(layout)::value>
                <<<grid.dims(), kTileThreads, 0, stream>>>(params);
            C10_CUDA_KERNEL_LAUNCH_CHECK();
          });
        });
      });
}

std::tuple<at::Tensor, at::Tensor> gwc_volume_backward_cuda(const at::Tensor& grad_volume, const at::Tensor& left,
                                                            const at::Tensor& right, int64_t max_disp,
                                                            int64_t num_groups) {
  check_gwc_volume_inputs(left, right, max_disp, num_groups);
  check_gwc_volume_grad(grad_volume, left, max_disp, num_groups);
  TORCH_CHECK(left.is_cuda(), "gwc_volume_backward (CUDA kernel): inputs must be CUDA tensors, got ", left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return gwc_volume_backward_host(
      grad_volume, left, right,
      [&](const at::Tensor& g, const at::Tensor& l, const at::Tensor& r, at::Tensor& grad_left,
          at::Tensor& grad_right) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_backward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          const StoredVolumeGradient<scalar_t, acc_t> gradient{
              g.const_data_ptr<scalar_t>(), num_groups, max_disp, l.size(2),
              l.size(3) % 4 == 0 && aligned4(g.const_data_ptr(), g.element_size())};
          launch_correlation_gather<scalar_t, acc_t>(gradient, l, r, grad_left, grad_right, num_groups, stream,
                                                     "gwc_volume_backward");
        });
      });
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("gwc_volume", &gwc_volume_forward_cuda);
  m.impl("gwc_volume_backward", &gwc_volume_backward_cuda);
}

}  // namespace igev_ext
