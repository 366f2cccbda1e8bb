// patch_volume's front: its schemas. Checks and output shape: patch_volume.h; kernels:
// cpu/patch_volume_cpu.cpp, cuda/patch_volume_cuda.cu; autograd and fake kernel: igev_ext/ops/patch_volume.py.
#include <torch/library.h>

TORCH_LIBRARY_FRAGMENT(igev_ext, m) {
  // docs/ops.md §2: Y[b,o,j,h,w] = sum_{c,t} weight[o,c,t] * V[b,c,k*j+t,h,w], V the max_disp-bin volume above,
  // k = weight.size(2); weight is [O, G, k] or the nn.Conv3d layout [O, G, k, 1, 1].
  m.def("patch_volume(Tensor left, Tensor right, Tensor weight, int max_disp, int num_groups) -> Tensor");
  m.def(
      "patch_volume_backward(Tensor grad, Tensor left, Tensor right, Tensor weight, int max_disp, "
      "int num_groups) -> (Tensor, Tensor, Tensor)");
}
