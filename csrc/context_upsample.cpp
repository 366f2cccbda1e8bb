// context_upsample's front: its schemas. Checks and output shape: context_upsample.h; kernels:
// cpu/context_upsample_cpu.cpp, cuda/context_upsample_cuda.cu; autograd and fake kernel:
// igev_ext/ops/context_upsample.py.
#include <torch/library.h>

TORCH_LIBRARY_FRAGMENT(igev_ext, m) {
  // docs/ops.md §5: out[b,0,y,x] = sum_{k<9} up_weights[b,k,y,x] * disp_low[b,0, y/f + k/3 - 1, x/f + k%3 - 1]
  // (zero outside), f = up_weights.size(2) / disp_low.size(2) (4 in the models).
  m.def("context_upsample(Tensor disp_low, Tensor up_weights) -> Tensor");
  m.def("context_upsample_backward(Tensor grad, Tensor disp_low, Tensor up_weights) -> (Tensor, Tensor)");
}
