// geometry_lookup (docs/ops.md §4): the preconditions of the composed lookup; its outputs are the
// component lookups', shaped by geo_volume_lookup.h, corr_lookup.h and feature_corr_lookup.h.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <optional>

#include "corr_lookup.h"
#include "feature_corr_lookup.h"
#include "geo_volume_lookup.h"

namespace igev_ext {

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

}  // namespace igev_ext
