// corr_lookup's front (docs/ops.md §4): the schemas of it and its backward, disparity-backward and accumulating
// ops, the output shape and preconditions, shared by the CPU and CUDA entries and by geometry_lookup, and the
// correlation gradients' host side (the forward's and disparity gradient's are lookup.h's). Kernels:
// cpu/corr_lookup_cpu.cpp, cuda/corr_lookup_cuda.cu (device code: cuda/geometry_lookup_kernels.cuh); autograd and
// fake kernels: igev_ext/ops/corr_lookup.py.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>
#include <torch/library.h>

#include <array>

#include "lookup.h"
#include "output_tensor.h"

namespace igev_ext {

// Its schemas, declared by cpu/corr_lookup_cpu.cpp (compiled in every build).
inline void define_corr_lookup_schemas(torch::Library& m) {
  // The stored all-pairs correlation [B, H, W, W2] and its pyramid (avg-pool 2 along W2) sampled at
  // w / 2^l - disp / 2^l + t -> [B, levels*(2r+1), H, W] fp32, channel l*T + t + r.
  m.def("corr_lookup(Tensor corr, Tensor disp, int levels, int radius) -> Tensor");
  m.def("corr_lookup_backward(Tensor grad, Tensor corr, Tensor disp, int levels, int radius) -> Tensor");
  // The same gradients added in place to contiguous fp32 (fp64) buffers of the sources' shapes (each bin the
  // lookup touched): a training step's iterations summed without a full-size gradient per iteration.
  m.def(
      "corr_lookup_backward_accumulate(Tensor(a!) grad_corr, Tensor grad, Tensor disp, int levels, int radius) "
      "-> ()");
  // Gradients with respect to disp (the models detach disp; these serve the optional disp_grad=True).
  m.def("corr_lookup_disp_backward(Tensor grad, Tensor corr, Tensor disp, int levels, int radius) -> Tensor");
}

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

// The correlation gradient's host side, shared by the devices: a gradient of corr's shape and dtype, the output
// gradient and disp cast to corr's lookup dtype; `launch(g, x, grad_corr)` runs the kernel, skipped for an empty
// corr.
template <typename Launch>
at::Tensor corr_lookup_backward_host(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                     Launch&& launch) {
  auto grad_corr = empty_output(corr.sizes(), corr.options());
  if (grad_corr.numel() == 0) return grad_corr;
  const auto x = disp.to(lookup_dtype(corr)).contiguous();
  const auto g = grad.to(lookup_dtype(corr)).contiguous();
  launch(g, x, grad_corr);
  return grad_corr;
}

// corr_lookup_backward_accumulate's host side, shared by the devices: the output gradient and disp cast to the
// buffer's dtype; `launch(g, x)` adds into the buffer, skipped for an empty one.
template <typename Launch>
void corr_lookup_backward_accumulate_host(const at::Tensor& grad_corr, const at::Tensor& grad, const at::Tensor& disp,
                                          Launch&& launch) {
  if (grad_corr.numel() == 0) return;
  const auto x = disp.to(grad_corr.scalar_type()).contiguous();
  const auto g = grad.to(grad_corr.scalar_type()).contiguous();
  launch(g, x);
}

}  // namespace igev_ext
