// feature_corr_lookup's front (docs/ops.md §4): the schemas of it and its backward and disparity-backward ops, the
// output shape and preconditions, shared by the CPU and CUDA entries and by geometry_lookup, and the feature
// gradients' host side (the forward's and disparity gradient's are lookup.h's). Kernels:
// cpu/feature_corr_lookup_cpu.cpp, cuda/feature_corr_lookup_cuda.cu; autograd and fake kernels:
// igev_ext/ops/feature_corr_lookup.py.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>
#include <torch/library.h>

#include <array>
#include <tuple>

#include "lookup.h"
#include "output_tensor.h"

namespace igev_ext {

// Its schemas, declared by cpu/feature_corr_lookup_cpu.cpp (compiled in every build).
inline void define_feature_corr_lookup_schemas(torch::Library& m) {
  // The same lookup with the correlation computed on the fly from the features [B, C, H, W] / [B, C, H, W2]:
  // level l correlates against right pooled l times along width (linearity), nothing O(H*W*W2) is stored.
  m.def("feature_corr_lookup(Tensor left, Tensor right, Tensor disp, int levels, int radius) -> Tensor");
  m.def(
      "feature_corr_lookup_backward(Tensor grad, Tensor left, Tensor right, Tensor disp, int levels, int radius) "
      "-> (Tensor, Tensor)");
  m.def(
      "feature_corr_lookup_disp_backward(Tensor grad, Tensor left, Tensor right, Tensor disp, int levels, "
      "int radius) -> Tensor");
}

// The lookup of the correlation of left [B, C, H, W] with right [B, C, H, W2] at `levels` levels:
// [B, levels * (2r+1), H, W], channel l*T + t + r, as corr_lookup's.
inline std::array<int64_t, 4> feature_corr_lookup_shape(const at::Tensor& left, int64_t levels, int64_t radius) {
  return {left.size(0), levels * taps(radius), left.size(2), left.size(3)};
}

inline void check_corr_features(const at::Tensor& left, const at::Tensor& right, const at::Tensor& disp,
                                int64_t levels, int64_t radius, const char* op = "feature_corr_lookup",
                                const char* levels_name = "levels") {
  check_disp(disp, op);
  check_feature_pair(op, left, right, /*right_width_free=*/true);
  check_matches_disp(op, "left", left, {left.size(0), left.size(2), left.size(3)}, disp);
  check_levels(op, levels_name, levels, right.size(3), "right", pixels(disp));
  check_radius(op, radius);
  check_lookup_output(op, feature_corr_lookup_shape(left, levels, radius), radius);
}

// The feature gradients' host side, shared by the devices: gradients of the features' shapes and dtype (zero
// where a side has no pixels: nothing correlates), the output gradient and disp cast to the lookup dtype;
// `launch(g, x, grad_left, grad_right)` runs the kernels.
template <typename Launch>
std::tuple<at::Tensor, at::Tensor> feature_corr_lookup_backward_host(const at::Tensor& grad, const at::Tensor& left,
                                                                     const at::Tensor& right, const at::Tensor& disp,
                                                                     Launch&& launch) {
  auto grad_left = empty_output(left.sizes(), left.options());
  auto grad_right = empty_output(right.sizes(), right.options());
  if (grad_left.numel() == 0 || grad_right.numel() == 0) {
    grad_left.zero_();
    grad_right.zero_();
    return {grad_left, grad_right};
  }
  const auto x = disp.to(lookup_dtype(left)).contiguous();
  const auto g = grad.to(lookup_dtype(left)).contiguous();
  launch(g, x, grad_left, grad_right);
  return {grad_left, grad_right};
}

}  // namespace igev_ext
