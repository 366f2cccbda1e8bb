// geo_volume_lookup's front: its schemas. Checks and output shape: geo_volume_lookup.h; kernels:
// cpu/geo_volume_lookup_cpu.cpp, cuda/geo_volume_lookup_cuda.cu (device code: cuda/geometry_lookup_kernels.cuh);
// autograd and fake kernels: igev_ext/ops/geo_volume_lookup.py.
#include <torch/library.h>

TORCH_LIBRARY_FRAGMENT(igev_ext, m) {
  // docs/ops.md §4: per volume [B, C, D, H, W], its `levels` pyramid (avg-pool 2 along D) sampled at
  // disp * scale / 2^l + t, t = -radius..radius -> [B, levels*C*(2r+1), H, W] fp32, channel (l*C + c)*T + t + r.
  m.def(
      "geo_volume_lookup(Tensor[] volumes, Tensor disp, float[] scales, int[] levels, int radius) -> Tensor[]");
  m.def(
      "geo_volume_lookup_backward(Tensor[] grads, Tensor[] volumes, Tensor disp, float[] scales, int[] levels, "
      "int radius) -> Tensor[]");
  // The same gradients added in place to contiguous fp32 (fp64) buffers of the sources' shapes (each bin the
  // lookup touched): a training step's iterations summed without a full-size gradient per iteration.
  m.def(
      "geo_volume_lookup_backward_accumulate(Tensor(a!)[] grad_volumes, Tensor[] grads, Tensor disp, float[] scales, "
      "int[] levels, int radius) -> ()");
  // Gradients with respect to disp (the models detach disp; these serve the optional disp_grad=True).
  m.def(
      "geo_volume_lookup_disp_backward(Tensor[] grads, Tensor[] volumes, Tensor disp, float[] scales, int[] levels, "
      "int radius) -> Tensor");
}
