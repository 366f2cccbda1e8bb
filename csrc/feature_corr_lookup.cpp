// feature_corr_lookup's front: its schemas. Checks and output shape: feature_corr_lookup.h; kernels:
// cpu/feature_corr_lookup_cpu.cpp, cuda/feature_corr_lookup_cuda.cu; autograd and fake kernels:
// igev_ext/ops/feature_corr_lookup.py.
#include <torch/library.h>

TORCH_LIBRARY_FRAGMENT(igev_ext, m) {
  // The same lookup with the correlation computed on the fly from the features [B, C, H, W] / [B, C, H, W2]:
  // level l correlates against right pooled l times along width (linearity), nothing O(H*W*W2) is stored.
  m.def("feature_corr_lookup(Tensor left, Tensor right, Tensor disp, int levels, int radius) -> Tensor");
  m.def(
      "feature_corr_lookup_backward(Tensor grad, Tensor left, Tensor right, Tensor disp, int levels, int radius) "
      "-> (Tensor, Tensor)");
  m.def(
      "feature_corr_lookup_disp_backward(Tensor grad, Tensor left, Tensor right, Tensor disp, int levels, "
      "int radius) -> Tensor");
}
