// context_upsample's front (docs/ops.md §5): its schemas, output shape and preconditions, and the entries' host
// side after the checks (outputs, contiguous inputs), each taking the device's launch: shared by the devices'
// entries, cpu/context_upsample_cpu.cpp and cuda/context_upsample_cuda.cu. Autograd and fake kernel:
// igev_ext/ops/context_upsample.py.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>
#include <torch/library.h>

#include <array>
#include <tuple>

#include "checks.h"
#include "output_tensor.h"

namespace igev_ext {

// Its schemas, declared by cpu/context_upsample_cpu.cpp (compiled in every build).
inline void define_context_upsample_schemas(torch::Library& m) {
  // docs/ops.md §5: out[b,0,y,x] = sum_{k<9} up_weights[b,k,y,x] * disp_low[b,0, y/f + k/3 - 1, x/f + k%3 - 1]
  // (zero outside), f = up_weights.size(2) / disp_low.size(2) (4 in the models).
  m.def("context_upsample(Tensor disp_low, Tensor up_weights) -> Tensor");
  m.def("context_upsample_backward(Tensor grad, Tensor disp_low, Tensor up_weights) -> (Tensor, Tensor)");
}

// The upsampled disparity [B, 1, H, W] of up_weights [B, 9, H, W].
inline std::array<int64_t, 4> context_upsample_shape(const at::Tensor& up_weights) {
  return {up_weights.size(0), 1, up_weights.size(2), up_weights.size(3)};
}

// Returns the upsampling factor f = up_weights.size(2) / disp_low.size(2) (1 for empty inputs).
inline int64_t check_context_upsample(const at::Tensor& disp_low, const at::Tensor& up_weights) {
  constexpr const char* op = "context_upsample";
  check_float_dtype(op, "disp_low", disp_low);
  check_float_dtype(op, "up_weights", up_weights);
  TORCH_CHECK_VALUE(disp_low.dim() == 4 && disp_low.size(1) == 1, op, ": disp_low must be [B, 1, h, w], got shape ",
                    py(disp_low));
  TORCH_CHECK_VALUE(up_weights.dim() == 4 && up_weights.size(1) == 9 && up_weights.size(0) == disp_low.size(0), op,
                    ": up_weights must be [B, 9, f*h, f*w] for disp_low of shape ", py(disp_low), ", got shape ",
                    py(up_weights));
  TORCH_CHECK_TYPE(disp_low.scalar_type() == up_weights.scalar_type(), op,
                   ": disp_low and up_weights must have the same dtype, got ", py(disp_low.scalar_type()), " and ",
                   py(up_weights.scalar_type()));
  TORCH_CHECK_VALUE(disp_low.device() == up_weights.device(), op,
                    ": disp_low and up_weights must be on one device, got ", disp_low.device(), " and ",
                    up_weights.device());
  const int64_t h = disp_low.size(2), w = disp_low.size(3), H = up_weights.size(2), W = up_weights.size(3);
  if (h == 0 && w == 0) {  // any factor: nothing to upsample
    TORCH_CHECK_VALUE(H == 0 && W == 0, op, ": up_weights of shape ", py(up_weights),
                      " must be empty in H and W for disp_low of shape ", py(disp_low));
    return 1;
  }
  const int64_t f = h != 0 ? H / h : W / w;  // an empty side takes the other side's factor
  TORCH_CHECK_VALUE(f >= 1 && H == f * h && W == f * w, op, ": up_weights of shape ", py(up_weights),
                    " must be a whole multiple f >= 1 of disp_low of shape ", py(disp_low), " in both H and W");
  return f;
}

inline void check_context_upsample_grad(const at::Tensor& grad, const at::Tensor& up_weights) {
  TORCH_CHECK(grad.sizes() == at::IntArrayRef(context_upsample_shape(up_weights)),
              "context_upsample_backward: grad must be [B, 1, H, W] for up_weights ", up_weights.sizes(), ", got ",
              grad.sizes());
}

// The forward's host side: the output in up_weights' dtype, contiguous inputs; `launch(d, wt, out)` runs the
// kernel, skipped for an empty output.
template <typename Launch>
at::Tensor context_upsample_forward_host(const at::Tensor& disp_low, const at::Tensor& up_weights, Launch&& launch) {
  auto out = empty_output(context_upsample_shape(up_weights), up_weights.options());
  if (out.numel() == 0) return out;
  const auto d = disp_low.contiguous();
  const auto wt = up_weights.contiguous();
  launch(d, wt, out);
  return out;
}

// The backward's host side: the gradients of disp_low and up_weights (disp_low's zero when there are no fine
// pixels), grad cast to up_weights' dtype, contiguous inputs; `launch(g, d, wt, grad_disp, grad_weights)` runs
// the kernels.
template <typename Launch>
std::tuple<at::Tensor, at::Tensor> context_upsample_backward_host(const at::Tensor& grad, const at::Tensor& disp_low,
                                                                  const at::Tensor& up_weights, Launch&& launch) {
  auto grad_disp = empty_output(disp_low.sizes(), disp_low.options());
  auto grad_weights = empty_output(up_weights.sizes(), up_weights.options());
  if (grad_weights.numel() == 0) return {grad_disp.zero_(), grad_weights};
  const auto g = grad.to(up_weights.scalar_type()).contiguous();
  const auto d = disp_low.contiguous();
  const auto wt = up_weights.contiguous();
  launch(g, d, wt, grad_disp, grad_weights);
  return {grad_disp, grad_weights};
}

}  // namespace igev_ext
