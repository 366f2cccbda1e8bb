// Preconditions of the patch_volume ops (SPEC.md §2), shared by the CPU and
// CUDA entries.
#pragma once

#include "gwc_volume_checks.h"

namespace igev_ext {

// The patch weight as [O, G, k]: accepts the nn.Conv3d layout [O, G, k, 1, 1] too.
inline at::Tensor patch_weight_3d(const at::Tensor& weight) {
  TORCH_CHECK(weight.dim() == 3 || (weight.dim() == 5 && weight.size(3) == 1 && weight.size(4) == 1),
              "patch_volume: weight must be [O, G, k] or [O, G, k, 1, 1], got shape ", weight.sizes());
  return weight.dim() == 3 ? weight : weight.flatten(2);
}

inline void check_patch_volume_inputs(const at::Tensor& left, const at::Tensor& right, const at::Tensor& weight,
                                      int64_t max_disp, int64_t num_groups) {
  check_gwc_volume_inputs(left, right, max_disp, num_groups);
  const auto w = patch_weight_3d(weight);
  TORCH_CHECK(at::isFloatingType(w.scalar_type()), "patch_volume: weight must be floating point, got ",
              w.scalar_type());
  TORCH_CHECK(w.device() == left.device(), "patch_volume: weight must be on the features' device ", left.device(),
              ", got ", w.device());
  TORCH_CHECK(w.size(0) >= 1 && w.size(1) == num_groups && w.size(2) >= 1,
              "patch_volume: weight must be [O, num_groups = ", num_groups, ", k], got shape ", weight.sizes());
  TORCH_CHECK(max_disp % w.size(2) == 0, "patch_volume: max_disp = ", max_disp,
              " must be a multiple of the patch size k = ", w.size(2), " (weight shape ", weight.sizes(), ")");
}

inline void check_patch_volume_grad(const at::Tensor& grad, const at::Tensor& left, const at::Tensor& weight,
                                    int64_t max_disp) {
  const auto w = patch_weight_3d(weight);
  const std::vector<int64_t> expected{left.size(0), w.size(0), max_disp / w.size(2), left.size(2), left.size(3)};
  TORCH_CHECK(grad.sizes() == at::IntArrayRef(expected), "patch_volume_backward: grad must have shape ",
              at::IntArrayRef(expected), ", got ", grad.sizes());
  TORCH_CHECK(grad.scalar_type() == left.scalar_type(), "patch_volume_backward: grad must have dtype ",
              left.scalar_type(), ", got ", grad.scalar_type());
  TORCH_CHECK(grad.device() == left.device(), "patch_volume_backward: grad must be on ", left.device(), ", got ",
              grad.device());
}

}  // namespace igev_ext
