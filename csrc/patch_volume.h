// patch_volume's front (docs/ops.md §2): its schemas, output shape, preconditions and the weight layout its kernels
// take, shared by the CPU and CUDA entries (and by multi_range_volumes, whose later ranges are patch volumes).
// Kernels: cpu/patch_volume_cpu.cpp, cuda/patch_volume_cuda.cu; autograd and fake kernel:
// igev_ext/ops/patch_volume.py.
#pragma once

#include <torch/library.h>

#include <array>
#include <string>
#include <vector>

#include "gwc_volume.h"

namespace igev_ext {

// Its schemas, declared by cpu/patch_volume_cpu.cpp (compiled in every build).
inline void define_patch_volume_schemas(torch::Library& m) {
  // docs/ops.md §2: Y[b,o,j,h,w] = sum_{c,t} weight[o,c,t] * V[b,c,k*j+t,h,w], V the max_disp-bin volume above,
  // k = weight.size(2); weight is [O, G, k] or the nn.Conv3d layout [O, G, k, 1, 1].
  m.def("patch_volume(Tensor left, Tensor right, Tensor weight, int max_disp, int num_groups) -> Tensor");
  m.def(
      "patch_volume_backward(Tensor grad, Tensor left, Tensor right, Tensor weight, int max_disp, "
      "int num_groups) -> (Tensor, Tensor, Tensor)");
}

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

// Y [B, O, max_disp / k, H, W] of left [B, C, H, W] and weight [O, G, k] (or [O, G, k, 1, 1]).
inline std::array<int64_t, 5> patch_volume_shape(const at::Tensor& left, const at::Tensor& weight, int64_t max_disp) {
  return {left.size(0), weight.size(0), max_disp / weight.size(2), left.size(2), left.size(3)};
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
  check_output_size(op, patch_volume_shape(left, weight, max_disp), left.element_size(),
                    "max_disp = " + std::to_string(max_disp));
}

inline void check_patch_volume_grad(const at::Tensor& grad, const at::Tensor& left, const at::Tensor& weight,
                                    int64_t max_disp) {
  const auto expected = patch_volume_shape(left, weight, max_disp);
  TORCH_CHECK(grad.sizes() == at::IntArrayRef(expected), "patch_volume_backward: grad must have shape ",
              at::IntArrayRef(expected), ", got ", grad.sizes());
  TORCH_CHECK(grad.scalar_type() == left.scalar_type(), "patch_volume_backward: grad must have dtype ",
              left.scalar_type(), ", got ", grad.scalar_type());
  TORCH_CHECK(grad.device() == left.device(), "patch_volume_backward: grad must be on ", left.device(), ", got ",
              grad.device());
}

}  // namespace igev_ext
