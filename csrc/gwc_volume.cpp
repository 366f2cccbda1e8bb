// gwc_volume's front: its schemas. Checks and output shape: gwc_volume.h; kernels: cpu/gwc_volume_cpu.cpp,
// cuda/gwc_volume_cuda.cu; autograd and fake kernel: igev_ext/ops/gwc_volume.py.
#include <torch/library.h>

TORCH_LIBRARY_FRAGMENT(igev_ext, m) {
  // docs/ops.md §1: V[b,g,d,h,w] = mean_{c in g} L[b,c,h,w] * R[b,c,h,w-d], 0 for w < d.
  m.def("gwc_volume(Tensor left, Tensor right, int max_disp, int num_groups) -> Tensor");
  m.def(
      "gwc_volume_backward(Tensor grad_volume, Tensor left, Tensor right, int max_disp, "
      "int num_groups) -> (Tensor, Tensor)");
}
