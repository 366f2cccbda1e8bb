// multi_range_volumes' front (docs/ops.md §2): its schemas, output shapes and preconditions, shared by the CPU and
// CUDA entries. Output 0 is the gwc volume's first ranges[0] bins, each later output a patch volume. Kernels (the
// patch volumes'): cpu/patch_volume_cpu.cpp, cuda/patch_volume_cuda.cu; autograd and fake kernel:
// igev_ext/ops/multi_range_volumes.py.
#pragma once

#include <ATen/core/List.h>
#include <torch/library.h>

#include <array>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "patch_volume.h"

namespace igev_ext {

// Its schemas, declared by cpu/patch_volume_cpu.cpp (compiled in every build).
inline void define_multi_range_volumes_schemas(torch::Library& m) {
  // IGEV++'s volumes in one pass over V (max(ranges) bins): V[:, :, :J], J = ranges[0], then per later range r
  // (k = r / J) the patch volume of weights[i] over V[:, :, :r]. Backward: grads of unused outputs may be None.
  m.def(
      "multi_range_volumes(Tensor left, Tensor right, Tensor[] weights, int[] ranges, int num_groups) -> Tensor[]");
  m.def(
      "multi_range_volumes_backward(Tensor?[] grads, Tensor left, Tensor right, Tensor[] weights, int[] ranges, "
      "int num_groups) -> (Tensor, Tensor, Tensor[])");
}

// Output i [B, O_i, ranges[0], H, W]: O_0 = num_groups (the slice), O_i the out channels of weights[i - 1].
inline std::array<int64_t, 5> multi_range_volume_shape(const at::Tensor& left, at::TensorList weights,
                                                       at::IntArrayRef ranges, int64_t num_groups, size_t i) {
  return {left.size(0), i == 0 ? num_groups : weights[i - 1].size(0), ranges[0], left.size(2), left.size(3)};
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
  for (size_t i = 0; i < weights.size(); ++i) {
    check_patch_weight(std::string(op) + " (range " + std::to_string(ranges[i + 1]) + ")",
                       "weights[" + std::to_string(i) + "]", weights[i], left, num_groups, ranges[i + 1] / bins);
    check_output_size(op, multi_range_volume_shape(left, weights, ranges, num_groups, i + 1), left.element_size(),
                      "ranges[0] = " + std::to_string(bins));
  }
  check_output_size(op, multi_range_volume_shape(left, weights, ranges, num_groups, 0), left.element_size(),
                    "ranges[0] = " + std::to_string(bins));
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
    const auto expected = multi_range_volume_shape(left, weights, ranges, num_groups, i);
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
