// What the lookup ops (docs/ops.md §4: geo_volume_lookup, corr_lookup, feature_corr_lookup and
// geometry_lookup, which composes them) share: the lookup dtype, the disparity checks, the output-size
// bound, the gradient-buffer checks and the host side of the forward and disparity gradient of a lookup of one
// source (corr_lookup, feature_corr_lookup). Each op's own shape and checks are in csrc/<op>.h.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <array>
#include <string>

#include "checks.h"
#include "output_tensor.h"
#include "taps.h"

namespace igev_ext {

// Lookups return (and sample in) fp32, fp64 for fp64 sources so float64 gradchecks are exact; the
// gradient-sum buffers of the sources take the same dtype.
inline at::ScalarType lookup_dtype(const at::Tensor& source) {
  return source.scalar_type() == at::kDouble ? at::kDouble : at::kFloat;
}

inline void check_disp(const at::Tensor& disp, const char* op) {
  TORCH_CHECK_VALUE(disp.dim() == 4 && disp.size(1) == 1, op, ": disp must be [B, 1, H, W], got shape ", py(disp));
  check_float_dtype(op, "disp", disp);
}

// tensor's (B, H, W) = bhw and device against disp [B, 1, H, W].
inline void check_matches_disp(const char* op, const std::string& name, const at::Tensor& tensor,
                               std::array<int64_t, 3> bhw, const at::Tensor& disp) {
  TORCH_CHECK_VALUE(bhw[0] == disp.size(0) && bhw[1] == disp.size(2) && bhw[2] == disp.size(3), op, ": ", name,
                    " of shape ", py(tensor), " does not match disp of shape ", py(disp), " in B, H, W");
  TORCH_CHECK_VALUE(tensor.device() == disp.device(), op, ": ", name, " is on ", tensor.device(), ", disp on ",
                    disp.device());
}

inline int64_t pixels(const at::Tensor& disp) { return disp.size(0) * disp.size(2) * disp.size(3); }

// A lookup output [B, channels, H, W] of `shape` (checked as fp64, the widest lookup dtype).
inline void check_lookup_output(const char* op, at::IntArrayRef shape, int64_t radius) {
  check_output_size(op, shape, 8, "radius = " + std::to_string(radius));
}

// A backward's output gradient (named `name` in the message) must have the forward output's shape `expected`.
inline void check_lookup_grad(const char* op, const at::Tensor& grad, at::IntArrayRef expected,
                              const std::string& name = "grad") {
  TORCH_CHECK(grad.sizes() == expected, op, ": ", name, " must have shape ", expected, ", got ", grad.sizes());
}

// A gradient accumulated in place across iterations: a contiguous fp32 (fp64) buffer of its source's shape.
inline void check_accumulation_buffer(const char* op, const at::Tensor& buffer, size_t index) {
  TORCH_CHECK(buffer.is_contiguous() && (buffer.scalar_type() == at::kFloat || buffer.scalar_type() == at::kDouble),
              op, ": accumulation buffer ", index, " must be a contiguous float32 or float64 tensor, got ",
              buffer.scalar_type(), " with strides ", buffer.strides());
}

// A lookup forward's host side, shared by the devices: the output of `shape` in `source`'s lookup dtype and disp
// cast to it; `launch(x, out)` runs the kernel, skipped for an empty output.
template <typename Launch>
at::Tensor lookup_forward_host(const at::Tensor& source, at::IntArrayRef shape, const at::Tensor& disp,
                               Launch&& launch) {
  auto out = empty_output(shape, source.options().dtype(lookup_dtype(source)));
  if (out.numel() == 0) return out;
  const auto x = disp.to(lookup_dtype(source)).contiguous();
  launch(x, out);
  return out;
}

// A lookup's disparity gradient's host side, shared by the devices: computed in `source`'s lookup dtype, the
// output gradient and disp cast to it, returned in disp's dtype; `launch(g, x, grad_disp)` runs the kernel,
// skipped for an empty disp.
template <typename Launch>
at::Tensor lookup_disp_backward_host(const at::Tensor& source, const at::Tensor& grad, const at::Tensor& disp,
                                     Launch&& launch) {
  const auto dtype = lookup_dtype(source);
  auto grad_disp = empty_output(disp.sizes(), disp.options().dtype(dtype));
  if (grad_disp.numel() == 0) return grad_disp.to(disp.scalar_type());
  const auto x = disp.to(dtype).contiguous();
  const auto g = grad.to(dtype).contiguous();
  launch(g, x, grad_disp);
  return grad_disp.to(disp.scalar_type());
}

}  // namespace igev_ext
