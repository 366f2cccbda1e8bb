// geo_volume_lookup and its backward, disparity-backward and accumulating ops (docs/ops.md §4): the output
// shape and preconditions, shared by the CPU and CUDA entries and by geometry_lookup.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <array>
#include <cmath>
#include <string>

#include "lookup.h"

namespace igev_ext {

// The lookup of volume [B, C, D, H, W] at `levels` levels: [B, levels * C * (2r+1), H, W], channel
// (l*C + c)*T + t + r.
inline std::array<int64_t, 4> geo_volume_lookup_shape(const at::Tensor& volume, int64_t levels, int64_t radius) {
  return {volume.size(0), levels * volume.size(1) * taps(radius), volume.size(3), volume.size(4)};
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
    check_lookup_output(op, geo_volume_lookup_shape(v, count, radius), radius);
  }
}

// One output gradient per volume, each of its lookup's shape.
inline void check_geo_volume_grads(const char* op, at::TensorList grads, at::TensorList volumes,
                                   at::IntArrayRef levels, int64_t radius) {
  TORCH_CHECK(grads.size() == volumes.size(), op, ": expected ", volumes.size(), " gradients, got ", grads.size());
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto expected = geo_volume_lookup_shape(volumes[i], levels[i], radius);
    TORCH_CHECK(grads[i].sizes() == at::IntArrayRef(expected), op, ": grads[", i, "] must have shape ",
                at::IntArrayRef(expected), ", got ", grads[i].sizes());
  }
}

// geo_volume_lookup_backward_accumulate: the buffers stand for the volumes.
inline void check_geo_volume_accumulation(at::TensorList grad_volumes, at::TensorList grads, const at::Tensor& disp,
                                          at::ArrayRef<double> scales, at::IntArrayRef levels, int64_t radius) {
  check_geo_volumes(grad_volumes, disp, scales, levels, radius);
  check_geo_volume_grads("geo_volume_lookup_backward_accumulate", grads, grad_volumes, levels, radius);
  for (size_t i = 0; i < grad_volumes.size(); ++i)
    check_accumulation_buffer("geo_volume_lookup_backward_accumulate", grad_volumes[i], i);
}

}  // namespace igev_ext
