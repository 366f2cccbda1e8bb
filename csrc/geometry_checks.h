// Preconditions of the geometry lookup ops (docs/ops.md §4), shared by the devices.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <array>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include "checks.h"

namespace igev_ext {

// Lookups return (and sample in) fp32, fp64 for fp64 sources so float64 gradchecks are exact.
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

// A lookup output [B, channels, H, W] (checked as fp64, the widest lookup dtype).
inline void check_lookup_output(const char* op, const at::Tensor& disp, int64_t channels, int64_t radius) {
  check_output_size(op, {disp.size(0), channels, disp.size(2), disp.size(3)}, 8,
                    "radius = " + std::to_string(radius));
}

inline void check_geo_volumes(at::TensorList volumes, const at::Tensor& disp, at::ArrayRef<double> scales,
                              at::IntArrayRef levels, int64_t radius, const char* op = "geo_volume_lookup") {
  check_disp(disp, op);
  TORCH_CHECK_VALUE(!volumes.empty() && volumes.size() == scales.size() && volumes.size() == levels.size(), op,
                    ": volumes, scales and levels must be non-empty and of one length, got ", volumes.size(), ", ",
                    scales.size(), " and ", levels.size());
  check_radius(op, radius);
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    const std::string name = "volumes[" + std::to_string(i) + "]";
    TORCH_CHECK_VALUE(v.dim() == 5, op, ": ", name, " must be [B, C, D, H, W], got shape ", py(v));
    check_float_dtype(op, name, v);
    check_matches_disp(op, name, v, {v.size(0), v.size(3), v.size(4)}, disp);
    TORCH_CHECK_VALUE(std::isfinite(scales[i]), op, ": scales[", i, "] must be finite, got ", scales[i]);
    const int64_t count =
        check_levels(op, "levels[" + std::to_string(i) + "]", levels[i], v.size(2), name, pixels(disp));
    check_lookup_output(op, disp, count * v.size(1) * (2 * radius + 1), radius);
  }
}

inline void check_corr(const at::Tensor& corr, const at::Tensor& disp, int64_t levels, int64_t radius,
                       const char* op = "corr_lookup", const char* levels_name = "levels") {
  check_disp(disp, op);
  TORCH_CHECK_VALUE(corr.dim() == 4, op, ": corr must be [B, H, W, W2], got shape ", py(corr));
  check_float_dtype(op, "corr", corr);
  check_matches_disp(op, "corr", corr, {corr.size(0), corr.size(1), corr.size(2)}, disp);
  check_levels(op, levels_name, levels, corr.size(3), "corr", pixels(disp));
  check_radius(op, radius);
  check_lookup_output(op, disp, levels * (2 * radius + 1), radius);
}

inline void check_corr_features(const at::Tensor& left, const at::Tensor& right, const at::Tensor& disp,
                                int64_t levels, int64_t radius, const char* op = "feature_corr_lookup",
                                const char* levels_name = "levels") {
  check_disp(disp, op);
  for (const auto& [name, tensor] : {std::pair<const char*, const at::Tensor&>{"left", left}, {"right", right}}) {
    TORCH_CHECK_VALUE(tensor.dim() == 4, op, ": ", name, " must be [B, C, H, W], got shape ", py(tensor));
    check_float_dtype(op, name, tensor);
  }
  TORCH_CHECK_TYPE(left.scalar_type() == right.scalar_type(), op, ": left and right must have the same dtype, got ",
                   py(left.scalar_type()), " and ", py(right.scalar_type()));
  TORCH_CHECK_VALUE(left.size(0) == right.size(0) && left.size(1) == right.size(1) && left.size(2) == right.size(2),
                    op, ": left ", py(left), " and right ", py(right), " must agree in B, C, H");
  check_matches_disp(op, "left", left, {left.size(0), left.size(2), left.size(3)}, disp);
  check_matches_disp(op, "right", right, {right.size(0), right.size(2), left.size(3)}, disp);
  check_levels(op, levels_name, levels, right.size(3), "right", pixels(disp));
  check_radius(op, radius);
  check_lookup_output(op, disp, levels * (2 * radius + 1), radius);
}

// geometry_lookup: the volumes (may be none), then one correlation source (corr, or left and right) or none.
inline void check_geometry_lookup(at::TensorList volumes, const at::Tensor& disp, at::ArrayRef<double> scales,
                                  at::IntArrayRef levels, int64_t radius, const std::optional<at::Tensor>& corr,
                                  const std::optional<at::Tensor>& left, const std::optional<at::Tensor>& right,
                                  int64_t corr_levels) {
  constexpr const char* op = "geometry_lookup";
  TORCH_CHECK_VALUE(!(corr.has_value() && (left.has_value() || right.has_value())), op,
                    ": give one correlation source, corr or left and right, not both");
  TORCH_CHECK_VALUE(left.has_value() == right.has_value(), op,
                    ": the on-the-fly correlation needs both left and right, got ",
                    left.has_value() ? "left without right" : "right without left");
  TORCH_CHECK_VALUE(!volumes.empty() || corr.has_value() || left.has_value(), op,
                    ": nothing to look up: no volumes and no correlation source");
  if (!volumes.empty()) {
    check_geo_volumes(volumes, disp, scales, levels, radius, op);
  } else {
    TORCH_CHECK_VALUE(scales.empty() && levels.empty(), op,
                      ": volumes, scales and levels must be of one length, got 0, ", scales.size(), " and ",
                      levels.size());
  }
  if (corr.has_value()) {
    check_corr(*corr, disp, corr_levels, radius, op, "corr_levels");
  } else if (left.has_value()) {
    check_corr_features(*left, *right, disp, corr_levels, radius, op, "corr_levels");
  } else {
    check_int(op, "corr_levels", corr_levels, 1, 63);
  }
}

// A backward's output gradient must have the forward output's shape `expected`.
inline void check_lookup_grad(const char* op, const at::Tensor& grad, const std::vector<int64_t>& expected) {
  TORCH_CHECK(grad.sizes() == at::IntArrayRef(expected), op, ": grad must have shape ", at::IntArrayRef(expected),
              ", got ", grad.sizes());
}

// One output gradient per volume, each [B, levels * C * (2r+1), H, W].
inline void check_geo_volume_grads(const char* op, at::TensorList grads, at::TensorList volumes,
                                   at::IntArrayRef levels, int64_t radius) {
  TORCH_CHECK(grads.size() == volumes.size(), op, ": expected ", volumes.size(), " gradients, got ", grads.size());
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    const std::vector<int64_t> expected{v.size(0), levels[i] * v.size(1) * (2 * radius + 1), v.size(3), v.size(4)};
    TORCH_CHECK(grads[i].sizes() == at::IntArrayRef(expected), op, ": grads[", i, "] must have shape ",
                at::IntArrayRef(expected), ", got ", grads[i].sizes());
  }
}

// The output gradient of a lookup into corr [B, H, W, W2]: [B, levels * (2r+1), H, W].
inline void check_corr_lookup_grad(const char* op, const at::Tensor& grad, const at::Tensor& corr, int64_t levels,
                                   int64_t radius) {
  check_lookup_grad(op, grad, {corr.size(0), levels * (2 * radius + 1), corr.size(1), corr.size(2)});
}

// A gradient accumulated in place across iterations: a contiguous fp32 (fp64) buffer of its source's shape.
inline void check_accumulation_buffer(const char* op, const at::Tensor& buffer, size_t index) {
  TORCH_CHECK(buffer.is_contiguous() && (buffer.scalar_type() == at::kFloat || buffer.scalar_type() == at::kDouble),
              op, ": accumulation buffer ", index, " must be a contiguous float32 or float64 tensor, got ",
              buffer.scalar_type(), " with strides ", buffer.strides());
}

// geo_volume_lookup_backward_accumulate: the buffers stand for the volumes.
inline void check_geo_volume_accumulation(at::TensorList grad_volumes, at::TensorList grads, const at::Tensor& disp,
                                          at::ArrayRef<double> scales, at::IntArrayRef levels, int64_t radius) {
  check_geo_volumes(grad_volumes, disp, scales, levels, radius);
  check_geo_volume_grads("geo_volume_lookup_backward_accumulate", grads, grad_volumes, levels, radius);
  for (size_t i = 0; i < grad_volumes.size(); ++i)
    check_accumulation_buffer("geo_volume_lookup_backward_accumulate", grad_volumes[i], i);
}

// corr_lookup_backward_accumulate: the buffer stands for the correlation.
inline void check_corr_accumulation(const at::Tensor& grad_corr, const at::Tensor& grad, const at::Tensor& disp,
                                    int64_t levels, int64_t radius) {
  check_corr(grad_corr, disp, levels, radius);
  check_corr_lookup_grad("corr_lookup_backward_accumulate", grad, grad_corr, levels, radius);
  check_accumulation_buffer("corr_lookup_backward_accumulate", grad_corr, 0);
}

}  // namespace igev_ext
