// Host launch of the feature-gradient gathers of correlation_gather.cuh.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/cuda/CUDAException.h>
#include <cuda_runtime.h>

#include "correlation_gather.cuh"
#include "grid_check.h"
#include "staging.cuh"

namespace igev_ext {
namespace {

// Writes grad_left and grad_right ([B, C, H, W], contiguous) from the implicit volume's gradient, in image
// rows [h_begin, h_begin + rows) (default: all).
template <typename scalar_t, typename acc_t, typename Gradient>
void launch_correlation_gather(const Gradient& gradient, const at::Tensor& left, const at::Tensor& right,
                               at::Tensor& grad_left, at::Tensor& grad_right, int64_t num_groups,
                               cudaStream_t stream, const char* op, int64_t h_begin = 0, int64_t rows = -1) {
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3), Cg = C / num_groups;
  if (rows < 0) rows = H;
  const TileGrid grid = gather_grid(B, num_groups, rows, W, Cg);
  check_cuda_grid(grid, op);
  const int64_t element = left.element_size();
  const bool vector = W % 4 == 0 && aligned4(left.const_data_ptr(), element) &&
                      aligned4(right.const_data_ptr(), element) && aligned4(grad_left.const_data_ptr(), element) &&
                      aligned4(grad_right.const_data_ptr(), element);
  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(Cg);
  // dL reads the right features, dR the left ones.
  const CorrelationGatherParams<scalar_t, acc_t> left_params{right.const_data_ptr<scalar_t>(),
                                                             grad_left.mutable_data_ptr<scalar_t>(), C, H, W,
                                                             num_groups, h_begin, rows, inv_cg, vector};
  const CorrelationGatherParams<scalar_t, acc_t> right_params{left.const_data_ptr<scalar_t>(),
                                                              grad_right.mutable_data_ptr<scalar_t>(), C, H, W,
                                                              num_groups, h_begin, rows, inv_cg, vector};
  correlation_gather_cuda_kernel<scalar_t, acc_t, false, Gradient>
      <<<grid.dims(), gather_block(), 0, stream>>>(gradient, left_params);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  correlation_gather_cuda_kernel<scalar_t, acc_t, true, Gradient>
      <<<grid.dims(), gather_block(), 0, stream>>>(gradient, right_params);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

}  // namespace
}  // namespace igev_ext
