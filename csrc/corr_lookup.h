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
#include <string>
#include <vector>

#include "lookup.h"
#include "output_tensor.h"

namespace igev_ext {

// Its schemas, declared by cpu/corr_lookup_cpu.cpp (compiled in every build).
inline void define_corr_lookup_schemas(torch::Library& m) {
  // The stored all-pairs correlation [B, H, W, W2] and its pyramid (avg-pool 2 along W2) sampled at
  // w / 2^l - disp / 2^l + t -> [B, levels*(2r+1), H, W] fp32, channel l*T + t + r.
  m.def("corr_lookup(Tensor corr, Tensor disp, int levels, int radius) -> Tensor");
  m.def("corr_lookup_backward(Tensor grad, Tensor corr, Tensor disp, int levels, int radius) -> Tensor");
  // The gradients of several lookups (a training step's iterations: grads[k] the output gradient of the lookup at
  // disps[k]) added in place to a contiguous fp32 (fp64) buffer of corr's shape, one lookup after another (each bin
  // a lookup touched): summed without a full-size gradient per iteration, each element written once.
  m.def(
      "corr_lookup_backward_accumulate(Tensor(a!) grad_corr, Tensor[] grads, Tensor[] disps, int levels, "
      "int radius) -> ()");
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

// corr_lookup_backward_accumulate: the buffer stands for the correlation, looked up at each of disps.
inline void check_corr_accumulation(const at::Tensor& grad_corr, at::TensorList grads, at::TensorList disps,
                                    int64_t levels, int64_t radius) {
  const char* op = "corr_lookup_backward_accumulate";
  TORCH_CHECK_VALUE(!disps.empty() && grads.size() == disps.size(), op,
                    ": grads and disps must be non-empty and of one length, got ", grads.size(), " and ", disps.size());
  const auto expected = corr_lookup_shape(grad_corr, levels, radius);
  for (size_t k = 0; k < disps.size(); ++k) {
    check_corr(grad_corr, disps[k], levels, radius, op);
    check_lookup_grad(op, grads[k], expected, "grads[" + std::to_string(k) + "]");
  }
  check_accumulation_buffer(op, grad_corr, 0);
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

// corr_lookup_backward_accumulate's host side, shared by the devices: the lookups' output gradients and
// disparities cast to the buffer's dtype, in the lookups' order; `launch(gs, xs)` adds them all into the buffer,
// skipped for an empty one.
template <typename Launch>
void corr_lookup_backward_accumulate_host(const at::Tensor& grad_corr, at::TensorList grads, at::TensorList disps,
                                          Launch&& launch) {
  if (grad_corr.numel() == 0) return;
  std::vector<at::Tensor> gs, xs;
  for (size_t k = 0; k < disps.size(); ++k) {
    gs.push_back(grads[k].to(grad_corr.scalar_type()).contiguous());
    xs.push_back(disps[k].to(grad_corr.scalar_type()).contiguous());
  }
  launch(gs, xs);
}

}  // namespace igev_ext
