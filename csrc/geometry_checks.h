// Preconditions of the geometry lookup ops (SPEC.md §4), shared by the devices.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <vector>

namespace igev_ext {

// Lookups return (and sample in) fp32, fp64 for fp64 sources so float64 gradchecks are exact.
inline at::ScalarType lookup_dtype(const at::Tensor& source) {
  return source.scalar_type() == at::kDouble ? at::kDouble : at::kFloat;
}

inline void check_disp(const at::Tensor& disp, const char* op) {
  TORCH_CHECK(disp.dim() == 4 && disp.size(1) == 1, op, ": disp must be [B, 1, H, W], got shape ", disp.sizes());
  TORCH_CHECK(at::isFloatingType(disp.scalar_type()), op, ": disp must be floating point, got ", disp.scalar_type());
}

inline void check_geo_volumes(at::TensorList volumes, const at::Tensor& disp, at::ArrayRef<double> scales,
                              at::IntArrayRef levels, int64_t radius) {
  check_disp(disp, "geo_volume_lookup");
  TORCH_CHECK(!volumes.empty() && volumes.size() == scales.size() && volumes.size() == levels.size(),
              "geo_volume_lookup: volumes, scales and levels must be non-empty and of one length, got ",
              volumes.size(), ", ", scales.size(), " and ", levels.size());
  TORCH_CHECK(radius >= 0, "geo_volume_lookup: radius must be >= 0, got ", radius);
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    TORCH_CHECK(v.dim() == 5 && v.size(0) == disp.size(0) && v.size(3) == disp.size(2) && v.size(4) == disp.size(3),
                "geo_volume_lookup: volumes[", i, "] must be [B, C, D, H, W] matching disp ", disp.sizes(), ", got ",
                v.sizes());
    TORCH_CHECK(at::isFloatingType(v.scalar_type()), "geo_volume_lookup: volumes[", i,
                "] must be floating point, got ", v.scalar_type());
    TORCH_CHECK(v.device() == disp.device(), "geo_volume_lookup: volumes[", i, "] is on ", v.device(),
                ", disp on ", disp.device());
    TORCH_CHECK(levels[i] >= 1, "geo_volume_lookup: levels[", i, "] must be >= 1, got ", levels[i]);
  }
}

inline void check_corr(const at::Tensor& corr, const at::Tensor& disp, int64_t levels, int64_t radius) {
  check_disp(disp, "corr_lookup");
  TORCH_CHECK(corr.dim() == 4 && corr.size(0) == disp.size(0) && corr.size(1) == disp.size(2) &&
                  corr.size(2) == disp.size(3),
              "corr_lookup: corr must be [B, H, W, W2] matching disp ", disp.sizes(), ", got ", corr.sizes());
  TORCH_CHECK(at::isFloatingType(corr.scalar_type()), "corr_lookup: corr must be floating point, got ",
              corr.scalar_type());
  TORCH_CHECK(corr.device() == disp.device(), "corr_lookup: corr is on ", corr.device(), ", disp on ", disp.device());
  TORCH_CHECK(levels >= 1, "corr_lookup: levels must be >= 1, got ", levels);
  TORCH_CHECK(radius >= 0, "corr_lookup: radius must be >= 0, got ", radius);
}

inline void check_corr_features(const at::Tensor& left, const at::Tensor& right, const at::Tensor& disp,
                                int64_t levels, int64_t radius) {
  check_disp(disp, "feature_corr_lookup");
  TORCH_CHECK(left.dim() == 4 && right.dim() == 4 && left.size(0) == disp.size(0) && left.size(2) == disp.size(2) &&
                  left.size(3) == disp.size(3) && right.size(0) == left.size(0) && right.size(1) == left.size(1) &&
                  right.size(2) == left.size(2),
              "feature_corr_lookup: left [B, C, H, W] and right [B, C, H, W2] must match disp ", disp.sizes(),
              ", got ", left.sizes(), " and ", right.sizes());
  TORCH_CHECK(at::isFloatingType(left.scalar_type()) && left.scalar_type() == right.scalar_type(),
              "feature_corr_lookup: left and right must share one floating dtype, got ", left.scalar_type(), " and ",
              right.scalar_type());
  TORCH_CHECK(left.device() == disp.device() && right.device() == disp.device(),
              "feature_corr_lookup: left, right and disp must share one device, got ", left.device(), ", ",
              right.device(), " and ", disp.device());
  TORCH_CHECK(levels >= 1, "feature_corr_lookup: levels must be >= 1, got ", levels);
  TORCH_CHECK(radius >= 0, "feature_corr_lookup: radius must be >= 0, got ", radius);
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
