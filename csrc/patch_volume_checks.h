// Preconditions of the patch_volume and multi_range_volumes ops (docs/ops.md §2)
// and the weight layout their kernels take, shared by the CPU and CUDA entries.
#pragma once

#include <ATen/core/List.h>

#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "gwc_volume_checks.h"

namespace igev_ext {

// The patch weight as [O, G, k]: accepts the nn.Conv3d layout [O, G, k, 1, 1] too (checked by check_patch_weight).
inline at::Tensor patch_weight_3d(const at::Tensor& weight) {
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

// A patch weight [O, G, k] or [O, G, k, 1, 1] with G = num_groups (and k = patch_size where given).
inline void check_patch_weight(const std::string& op, const std::string& name, const at::Tensor& weight,
                               const at::Tensor& features, int64_t num_groups, int64_t patch_size = 0) {
  const char* o = op.c_str();
  TORCH_CHECK_VALUE(weight.dim() == 3 || (weight.dim() == 5 && weight.size(3) == 1 && weight.size(4) == 1), o, ": ",
                    name, " must be [O, G, k] or [O, G, k, 1, 1], got shape ", py(weight));
  check_float_dtype(o, name, weight);
  TORCH_CHECK_VALUE(weight.device() == features.device(), o, ": ", name, " must be on the features' device ",
                    features.device(), ", got ", weight.device());
  TORCH_CHECK_VALUE(weight.size(0) >= 1 && weight.size(1) == num_groups && weight.size(2) >= 1, o, ": ", name,
                    " must be [O, num_groups = ", num_groups, ", k], got shape ", py(weight));
  TORCH_CHECK_VALUE(patch_size == 0 || weight.size(2) == patch_size, o, ": ", name, " of shape ", py(weight),
                    " has patch size ", weight.size(2), ", its range needs ", patch_size);
}

inline void check_patch_volume_inputs(const at::Tensor& left, const at::Tensor& right, const at::Tensor& weight,
                                      int64_t max_disp, int64_t num_groups) {
  constexpr const char* op = "patch_volume";
  check_feature_pair(op, left, right);
  check_int(op, "max_disp", max_disp, 1);
  check_groups(op, left, num_groups);
  check_patch_weight(op, "weight", weight, left, num_groups);
  TORCH_CHECK_VALUE(max_disp % weight.size(2) == 0, op, ": max_disp = ", max_disp,
                    " must be a multiple of the patch size k = ", weight.size(2), " (weight shape ", py(weight), ")");
  check_output_size(op, {left.size(0), weight.size(0), max_disp / weight.size(2), left.size(2), left.size(3)},
                    left.element_size(), "max_disp = " + std::to_string(max_disp));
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
  constexpr const char* op = "multi_range_volumes";
  check_feature_pair(op, left, right);
  check_groups(op, left, num_groups);
  TORCH_CHECK_VALUE(!ranges.empty(), op, ": ranges must not be empty");
  for (size_t i = 0; i < ranges.size(); ++i) check_int(op, "ranges[" + std::to_string(i) + "]", ranges[i], 1);
  for (size_t i = 1; i < ranges.size(); ++i)
    TORCH_CHECK_VALUE(ranges[i] > ranges[i - 1], op, ": ranges must be strictly increasing, got ", py(ranges));
  const int64_t bins = ranges[0];
  for (const int64_t value : ranges) {
    std::ostringstream size;  // Python's f"{value / bins:g}"
    size << static_cast<double>(value) / static_cast<double>(bins);
    TORCH_CHECK_VALUE(value % bins == 0, op, ": range ", value, " is not a whole multiple of the smallest range ",
                      bins, " (ranges ", py(ranges), "): its patch size would be ", size.str());
  }
  TORCH_CHECK_VALUE(weights.size() + 1 == ranges.size(), op, ": expected one weight per range after the first (",
                    ranges.size() - 1, " for ranges ", py(ranges), "), got ", weights.size());
  const int64_t B = left.size(0), H = left.size(2), W = left.size(3);
  for (size_t i = 0; i < weights.size(); ++i) {
    check_patch_weight(std::string(op) + " (range " + std::to_string(ranges[i + 1]) + ")",
                       "weights[" + std::to_string(i) + "]", weights[i], left, num_groups, ranges[i + 1] / bins);
    check_output_size(op, {B, weights[i].size(0), bins, H, W}, left.element_size(),
                      "ranges[0] = " + std::to_string(bins));
  }
  check_output_size(op, {B, num_groups, bins, H, W}, left.element_size(), "ranges[0] = " + std::to_string(bins));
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
