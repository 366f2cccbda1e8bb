// corr_lookup's front: its schemas. Checks and output shape: corr_lookup.h; kernels: cpu/corr_lookup_cpu.cpp,
// cuda/corr_lookup_cuda.cu (device code: cuda/geometry_lookup_kernels.cuh); autograd and fake kernels:
// igev_ext/ops/corr_lookup.py.
#include <torch/library.h>

TORCH_LIBRARY_FRAGMENT(igev_ext, m) {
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
