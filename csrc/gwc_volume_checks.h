// Preconditions of the gwc_volume ops, shared by the CPU and CUDA entries so
// both devices reject bad input with the same message.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

namespace igev_ext {

inline void check_gwc_volume_inputs(
    const at::Tensor& left, const at::Tensor& right, int64_t max_disp, int64_t num_groups) {
  TORCH_CHECK(left.dim() == 4, "gwc_volume: left must be [B, C, H, W], got shape ", left.sizes());
  TORCH_CHECK(right.dim() == 4, "gwc_volume: right must be [B, C, H, W], got shape ", right.sizes());
  TORCH_CHECK(left.sizes() == right.sizes(), "gwc_volume: left and right must have the same shape, got ",
              left.sizes(), " and ", right.sizes());
  TORCH_CHECK(left.scalar_type() == right.scalar_type(), "gwc_volume: left and right must have the same dtype, got ",
              left.scalar_type(), " and ", right.scalar_type());
  TORCH_CHECK(left.device() == right.device(), "gwc_volume: left and right must be on the same device, got ",
              left.device(), " and ", right.device());
  TORCH_CHECK(at::isFloatingType(left.scalar_type()),
              "gwc_volume: left and right must be floating point, got ", left.scalar_type());
  TORCH_CHECK(max_disp >= 1, "gwc_volume: max_disp must be >= 1, got ", max_disp);
  TORCH_CHECK(num_groups >= 1, "gwc_volume: num_groups must be >= 1, got ", num_groups);
  TORCH_CHECK(left.size(1) >= 1 && left.size(1) % num_groups == 0, "gwc_volume: channels C = ", left.size(1),
              " must be a positive multiple of num_groups = ", num_groups, " (left shape ", left.sizes(), ")");
}

inline void check_gwc_volume_grad(
    const at::Tensor& grad_volume, const at::Tensor& left, int64_t max_disp, int64_t num_groups) {
  const std::vector<int64_t> expected{left.size(0), num_groups, max_disp, left.size(2), left.size(3)};
  TORCH_CHECK(grad_volume.sizes() == at::IntArrayRef(expected), "gwc_volume_backward: grad_volume must have shape ",
              at::IntArrayRef(expected), ", got ", grad_volume.sizes());
  TORCH_CHECK(grad_volume.scalar_type() == left.scalar_type(),
              "gwc_volume_backward: grad_volume must have the features' dtype ", left.scalar_type(), ", got ",
              grad_volume.scalar_type());
  TORCH_CHECK(grad_volume.device() == left.device(), "gwc_volume_backward: grad_volume must be on ", left.device(),
              ", got ", grad_volume.device());
}

}  // namespace igev_ext
