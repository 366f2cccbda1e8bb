// multi_range_volumes' front: its schemas. Checks and output shapes: multi_range_volumes.h; kernels (the patch
// volumes'): cpu/patch_volume_cpu.cpp, cuda/patch_volume_cuda.cu; autograd and fake kernel:
// igev_ext/ops/multi_range_volumes.py.
#include <torch/library.h>

TORCH_LIBRARY_FRAGMENT(igev_ext, m) {
  // IGEV++'s volumes in one pass over V (max(ranges) bins): V[:, :, :J], J = ranges[0], then per later range r
  // (k = r / J) the patch volume of weights[i] over V[:, :, :r]. Backward: grads of unused outputs may be None.
  m.def(
      "multi_range_volumes(Tensor left, Tensor right, Tensor[] weights, int[] ranges, int num_groups) -> Tensor[]");
  m.def(
      "multi_range_volumes_backward(Tensor?[] grads, Tensor left, Tensor right, Tensor[] weights, int[] ranges, "
      "int num_groups) -> (Tensor, Tensor, Tensor[])");
}
