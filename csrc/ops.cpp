// Operator schemas of the igev_ext library: the one place every op is declared.
// Kernels register per device in csrc/cpu and csrc/cuda; fake kernels and
// autograd are registered from Python (igev_ext/_registrations.py).
#include <torch/library.h>

TORCH_LIBRARY(igev_ext, m) {
  // SPEC.md §1: V[b,g,d,h,w] = mean_{c in g} L[b,c,h,w] * R[b,c,h,w-d], 0 for w < d.
  m.def("gwc_volume(Tensor left, Tensor right, int max_disp, int num_groups) -> Tensor");
  m.def(
      "gwc_volume_backward(Tensor grad_volume, Tensor left, Tensor right, int max_disp, "
      "int num_groups) -> (Tensor, Tensor)");
}
