// Preconditions of the patch_volume and multi_range_volumes ops (SPEC.md §2)
// and the weight layout their kernels take, shared by the CPU and CUDA entries.
#pragma once

#include <ATen/core/List.h>

#include <optional>
#include <vector>

#include "gwc_volume_checks.h"

namespace igev_ext {

// The patch weight as [O, G, k]: accepts the nn.Conv3d layout [O, G, k, 1, 1] too.
inline at::Tensor patch_weight_3d(const at::Tensor& weight) {
  TORCH_CHECK(weight.dim() == 3 || (weight.dim() == 5 && weight.size(3) == 1 && weight.size(4) == 1),
              "patch_volume: weight must be [O, G, k] or [O, G, k, 1, 1], got shape ", weight.sizes());
  return weight.dim() == 3 ? weight : weight.flatten(2);
}

// The patch weight as [O, G, k] in the kernels' accumulation type, contiguous.
template <typename acc_t>
at::Tensor accumulation_weight(const at::Tensor& weight) {
  return patch_weight_3d(weight).to(c10::CppTypeToScalarType<acc_t>::value).contiguous();
}

template <typename acc_t>
std::vector<at::Tensor> accumulation_weights(at::TensorList weights) {
  std::vector<at::Tensor> out;
  for (const auto& weight : weights) out.push_back(accumulation_weight<acc_t>(weight));
  return out;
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

// multi_range_volumes: ranges strictly increasing, each a whole multiple k of ranges[0] (the bins of every
// output); the first is the plain slice, every later one takes a weight [O, G, k] (or [O, G, k, 1, 1]).
inline void check_multi_range_inputs(const at::Tensor& left, const at::Tensor& right, at::TensorList weights,
                                     at::IntArrayRef ranges, int64_t num_groups) {
  TORCH_CHECK(!ranges.empty(), "multi_range_volumes: ranges must not be empty");
  check_gwc_volume_inputs(left, right, ranges.back(), num_groups);
  TORCH_CHECK(ranges[0] >= 1, "multi_range_volumes: ranges must be positive, got ", ranges);
  for (size_t i = 1; i < ranges.size(); ++i) {
    TORCH_CHECK(ranges[i] > ranges[i - 1], "multi_range_volumes: ranges must be strictly increasing, got ", ranges);
    TORCH_CHECK(ranges[i] % ranges[0] == 0, "multi_range_volumes: range ", ranges[i],
                " is not a whole multiple of the smallest range ", ranges[0], " (ranges ", ranges, ")");
  }
  TORCH_CHECK(weights.size() + 1 == ranges.size(), "multi_range_volumes: expected one weight per range after the ",
              "first (", ranges.size() - 1, " for ranges ", ranges, "), got ", weights.size());
  for (size_t i = 0; i < weights.size(); ++i) {
    check_patch_volume_inputs(left, right, weights[i], ranges[i + 1], num_groups);
    TORCH_CHECK(patch_weight_3d(weights[i]).size(2) == ranges[i + 1] / ranges[0], "multi_range_volumes: the weight ",
                "of range ", ranges[i + 1], " must have patch size k = ", ranges[i + 1] / ranges[0], ", got shape ",
                weights[i].sizes());
  }
}

// The outputs' gradients (undefined: none reached that output), each checked against its output's shape.
inline std::vector<at::Tensor> check_multi_range_grads(const c10::List<std::optional<at::Tensor>>& grads,
                                                       const at::Tensor& left, at::TensorList weights,
                                                       at::IntArrayRef ranges, int64_t num_groups) {
  TORCH_CHECK(grads.size() == ranges.size(), "multi_range_volumes_backward: expected one gradient per range (",
              ranges.size(), "), got ", grads.size());
  std::vector<at::Tensor> out;
  for (size_t i = 0; i < grads.size(); ++i) {
    const std::optional<at::Tensor> grad = grads.get(i);
    out.push_back(grad.has_value() ? *grad : at::Tensor());
    if (!out.back().defined()) continue;
    const int64_t O = i == 0 ? num_groups : patch_weight_3d(weights[i - 1]).size(0);
    const std::vector<int64_t> expected{left.size(0), O, ranges[0], left.size(2), left.size(3)};
    TORCH_CHECK(out.back().sizes() == at::IntArrayRef(expected), "multi_range_volumes_backward: grads[", i,
                "] must have shape ", at::IntArrayRef(expected), ", got ", out.back().sizes());
    TORCH_CHECK(out.back().scalar_type() == left.scalar_type(), "multi_range_volumes_backward: grads[", i,
                "] must have dtype ", left.scalar_type(), ", got ", out.back().scalar_type());
    TORCH_CHECK(out.back().device() == left.device(), "multi_range_volumes_backward: grads[", i, "] must be on ",
                left.device(), ", got ", out.back().device());
  }
  return out;
}

}  // namespace igev_ext
