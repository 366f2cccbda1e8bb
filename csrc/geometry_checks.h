// Preconditions of the geometry lookup ops (SPEC.md §4), shared by the devices.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

namespace igev_ext {

inline void check_disp(const at::Tensor& disp, const char* op) {
  TORCH_CHECK(disp.dim() == 4 && disp.size(1) == 1, op, ": disp must be [B, 1, H, W], got shape ", disp.sizes());
  TORCH_CHECK(at::isFloatingType(disp.scalar_type()), op, ": disp must be floating point, got ", disp.scalar_type());
  TORCH_CHECK(disp.device().is_cpu(), op, " (CPU kernel): disp must be a CPU tensor, got ", disp.device());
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

}  // namespace igev_ext
