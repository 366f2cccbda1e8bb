// corr_lookup and its backward, disparity-backward and accumulating ops (docs/ops.md §4): the output
// shape and preconditions, shared by the CPU and CUDA entries and by geometry_lookup.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <array>

#include "lookup.h"

namespace igev_ext {

// The lookup of corr [B, H, W, W2] at `levels` levels: [B, levels * (2r+1), H, W], channel l*T + t + r.
inline std::array<int64_t, 4> corr_lookup_shape(const at::Tensor& corr, int64_t levels, int64_t radius) {
  return {corr.size(0), levels * taps(radius), corr.size(1), corr.size(2)};
}

inline void check_corr(const at::Tensor& corr, const at::Tensor& disp, int64_t levels, int64_t radius,
                       const char* op = "corr_lookup", const char* levels_name = "levels") {
  check_disp(disp, op);
  TORCH_CHECK_VALUE(corr.dim() == 4, op, ": corr must be [B, H, W, W2], got shape ", py(corr));
  check_float_dtype(op, "corr", corr);
  check_matches_disp(op, "corr", corr, {corr.size(0), corr.size(1), corr.size(2)}, disp);
  check_levels(op, levels_name, levels, corr.size(3), "corr", pixels(disp));
  check_radius(op, radius);
  check_lookup_output(op, corr_lookup_shape(corr, levels, radius), radius);
}

// corr_lookup_backward_accumulate: the buffer stands for the correlation.
inline void check_corr_accumulation(const at::Tensor& grad_corr, const at::Tensor& grad, const at::Tensor& disp,
                                    int64_t levels, int64_t radius) {
  check_corr(grad_corr, disp, levels, radius);
  check_lookup_grad("corr_lookup_backward_accumulate", grad, corr_lookup_shape(grad_corr, levels, radius));
  check_accumulation_buffer("corr_lookup_backward_accumulate", grad_corr, 0);
}

}  // namespace igev_ext
