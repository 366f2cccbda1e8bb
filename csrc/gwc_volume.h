// gwc_volume's front (docs/ops.md §1): its schemas, output shape and preconditions, shared by the CPU and CUDA
// entries (the feature-pair checks also by the patch volumes'): the checks of igev_ext/_checks.py with its
// messages; and the entries' host side after the checks, each taking the device's launch (the forward's also
// patch_volume's). Kernels: cpu/gwc_volume_cpu.cpp, cuda/gwc_volume_cuda.cu; autograd and fake kernel:
// igev_ext/ops/gwc_volume.py.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>
#include <torch/library.h>

#include <array>
#include <string>
#include <tuple>

#include "checks.h"
#include "output_tensor.h"

namespace igev_ext {

// Its schemas, declared by cpu/gwc_volume_cpu.cpp (compiled in every build).
inline void define_gwc_volume_schemas(torch::Library& m) {
  // docs/ops.md §1: V[b,g,d,h,w] = mean_{c in g} L[b,c,h,w] * R[b,c,h,w-d], 0 for w < d.
  m.def("gwc_volume(Tensor left, Tensor right, int max_disp, int num_groups) -> Tensor");
  m.def(
      "gwc_volume_backward(Tensor grad_volume, Tensor left, Tensor right, int max_disp, "
      "int num_groups) -> (Tensor, Tensor)");
}

// V [B, num_groups, max_disp, H, W] of left [B, C, H, W].
inline std::array<int64_t, 5> gwc_volume_shape(const at::Tensor& left, int64_t max_disp, int64_t num_groups) {
  return {left.size(0), num_groups, max_disp, left.size(2), left.size(3)};
}

inline void check_groups(const char* op, const at::Tensor& left, int64_t num_groups) {
  check_int(op, "num_groups", num_groups, 1);
  TORCH_CHECK_VALUE(left.size(1) >= 1 && left.size(1) % num_groups == 0, op, ": channels C = ", left.size(1),
                    " must be a positive multiple of num_groups = ", num_groups, " (left shape ", py(left), ")");
}

inline void check_gwc_volume_inputs(const at::Tensor& left, const at::Tensor& right, int64_t max_disp,
                                    int64_t num_groups) {
  constexpr const char* op = "gwc_volume";
  check_feature_pair(op, left, right);
  check_int(op, "max_disp", max_disp, 1);
  check_groups(op, left, num_groups);
  check_output_size(op, gwc_volume_shape(left, max_disp, num_groups), left.element_size(),
                    "max_disp = " + std::to_string(max_disp));
}

inline void check_gwc_volume_grad(
    const at::Tensor& grad_volume, const at::Tensor& left, int64_t max_disp, int64_t num_groups) {
  const auto expected = gwc_volume_shape(left, max_disp, num_groups);
  TORCH_CHECK_VALUE(grad_volume.sizes() == at::IntArrayRef(expected),
                    "gwc_volume_backward: grad_volume must have shape ", py(expected), ", got ", py(grad_volume));
  TORCH_CHECK_TYPE(grad_volume.scalar_type() == left.scalar_type(),
                   "gwc_volume_backward: grad_volume must have the features' dtype ", py(left.scalar_type()),
                   ", got ", py(grad_volume.scalar_type()));
  TORCH_CHECK_VALUE(grad_volume.device() == left.device(), "gwc_volume_backward: grad_volume must be on ",
                    left.device(), ", got ", grad_volume.device());
}

// The forward's host side of a volume of a feature pair (gwc_volume, patch_volume): the output of `shape` in the
// features' dtype, contiguous features; `launch(l, r, out)` runs the kernels, skipped for an empty output.
template <typename Launch>
at::Tensor feature_volume_forward_host(at::IntArrayRef shape, const at::Tensor& left, const at::Tensor& right,
                                       Launch&& launch) {
  auto out = empty_output(shape, left.options());
  if (out.numel() == 0) return out;
  const auto l = left.contiguous(), r = right.contiguous();
  launch(l, r, out);
  return out;
}

// gwc_volume_backward's host side: the features' gradients, contiguous inputs; `launch(g, l, r, grad_left,
// grad_right)` runs the kernels, skipped for empty features.
template <typename Launch>
std::tuple<at::Tensor, at::Tensor> gwc_volume_backward_host(const at::Tensor& grad_volume, const at::Tensor& left,
                                                            const at::Tensor& right, Launch&& launch) {
  auto grad_left = empty_output(left.sizes(), left.options());
  auto grad_right = empty_output(right.sizes(), right.options());
  if (grad_left.numel() == 0) return {grad_left, grad_right};
  const auto g = grad_volume.contiguous(), l = left.contiguous(), r = right.contiguous();
  launch(g, l, r, grad_left, grad_right);
  return {grad_left, grad_right};
}

}  // namespace igev_ext
