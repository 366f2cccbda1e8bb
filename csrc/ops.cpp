// Operator schemas of the igev_ext library: the one place every op is declared.
// Kernels register per device in csrc/cpu and csrc/cuda; fake kernels and
// autograd are registered from Python (igev_ext/_registrations.py).
#include <torch/library.h>

TORCH_LIBRARY(igev_ext, m) {
  // docs/ops.md §1: V[b,g,d,h,w] = mean_{c in g} L[b,c,h,w] * R[b,c,h,w-d], 0 for w < d.
  m.def("gwc_volume(Tensor left, Tensor right, int max_disp, int num_groups) -> Tensor");
  m.def(
      "gwc_volume_backward(Tensor grad_volume, Tensor left, Tensor right, int max_disp, "
      "int num_groups) -> (Tensor, Tensor)");
  // docs/ops.md §2: Y[b,o,j,h,w] = sum_{c,t} weight[o,c,t] * V[b,c,k*j+t,h,w], V the max_disp-bin volume above,
  // k = weight.size(2); weight is [O, G, k] or the nn.Conv3d layout [O, G, k, 1, 1].
  m.def("patch_volume(Tensor left, Tensor right, Tensor weight, int max_disp, int num_groups) -> Tensor");
  m.def(
      "patch_volume_backward(Tensor grad, Tensor left, Tensor right, Tensor weight, int max_disp, "
      "int num_groups) -> (Tensor, Tensor, Tensor)");
  // IGEV++'s volumes in one pass over V (max(ranges) bins): V[:, :, :J], J = ranges[0], then per later range r
  // (k = r / J) the patch volume of weights[i] over V[:, :, :r]. Backward: grads of unused outputs may be None.
  m.def(
      "multi_range_volumes(Tensor left, Tensor right, Tensor[] weights, int[] ranges, int num_groups) -> Tensor[]");
  m.def(
      "multi_range_volumes_backward(Tensor?[] grads, Tensor left, Tensor right, Tensor[] weights, int[] ranges, "
      "int num_groups) -> (Tensor, Tensor, Tensor[])");
  // docs/ops.md §4: per volume [B, C, D, H, W], its `levels` pyramid (avg-pool 2 along D) sampled at
  // disp * scale / 2^l + t, t = -radius..radius -> [B, levels*C*(2r+1), H, W] fp32, channel (l*C + c)*T + t + r.
  m.def(
      "geo_volume_lookup(Tensor[] volumes, Tensor disp, float[] scales, int[] levels, int radius) -> Tensor[]");
  m.def(
      "geo_volume_lookup_backward(Tensor[] grads, Tensor[] volumes, Tensor disp, float[] scales, int[] levels, "
      "int radius) -> Tensor[]");
  // The stored all-pairs correlation [B, H, W, W2] and its pyramid (avg-pool 2 along W2) sampled at
  // w / 2^l - disp / 2^l + t -> [B, levels*(2r+1), H, W] fp32, channel l*T + t + r.
  m.def("corr_lookup(Tensor corr, Tensor disp, int levels, int radius) -> Tensor");
  m.def("corr_lookup_backward(Tensor grad, Tensor corr, Tensor disp, int levels, int radius) -> Tensor");
  // The same gradients added in place to contiguous fp32 (fp64) buffers of the sources' shapes (each bin the
  // lookup touched): a training step's iterations summed without a full-size gradient per iteration.
  m.def(
      "geo_volume_lookup_backward_accumulate(Tensor(a!)[] grad_volumes, Tensor[] grads, Tensor disp, float[] scales, "
      "int[] levels, int radius) -> ()");
  m.def(
      "corr_lookup_backward_accumulate(Tensor(a!) grad_corr, Tensor grad, Tensor disp, int levels, int radius) "
      "-> ()");
  // Zeroed buffers for those sums: fp32 (fp64 for fp64 sources), contiguous, one per source's shape.
  m.def("gradient_sum_buffers(Tensor[] sources) -> Tensor[]");
  // Gradients with respect to disp (the models detach disp; these serve the optional disp_grad=True).
  m.def(
      "geo_volume_lookup_disp_backward(Tensor[] grads, Tensor[] volumes, Tensor disp, float[] scales, int[] levels, "
      "int radius) -> Tensor");
  m.def("corr_lookup_disp_backward(Tensor grad, Tensor corr, Tensor disp, int levels, int radius) -> Tensor");
  // The same lookup with the correlation computed on the fly from the features [B, C, H, W] / [B, C, H, W2]:
  // level l correlates against right pooled l times along width (linearity), nothing O(H*W*W2) is stored.
  m.def("feature_corr_lookup(Tensor left, Tensor right, Tensor disp, int levels, int radius) -> Tensor");
  m.def(
      "feature_corr_lookup_backward(Tensor grad, Tensor left, Tensor right, Tensor disp, int levels, int radius) "
      "-> (Tensor, Tensor)");
  m.def(
      "feature_corr_lookup_disp_backward(Tensor grad, Tensor left, Tensor right, Tensor disp, int levels, "
      "int radius) -> Tensor");
  // docs/ops.md §5: out[b,0,y,x] = sum_{k<9} up_weights[b,k,y,x] * disp_low[b,0, y/f + k/3 - 1, x/f + k%3 - 1]
  // (zero outside), f = up_weights.size(2) / disp_low.size(2) (4 in the models).
  m.def("context_upsample(Tensor disp_low, Tensor up_weights) -> Tensor");
  m.def("context_upsample_backward(Tensor grad, Tensor disp_low, Tensor up_weights) -> (Tensor, Tensor)");
  // One call per GRU iteration: every volume lookup, then (with corr, or with left and right for the
  // on-the-fly mode) the correlation lookup as the last output; the lookup kernels above composed in
  // one op with one autograd step (csrc/geometry_lookup.cpp). Backward: grads of unused outputs may be
  // None; returns the volumes' gradients and the source's ([corr], [left, right] or []).
  m.def(
      "geometry_lookup(Tensor[] volumes, Tensor disp, float[] scales, int[] levels, int radius, Tensor? corr, "
      "Tensor? left, Tensor? right, int corr_levels) -> Tensor[]");
  m.def(
      "geometry_lookup_backward(Tensor?[] grads, Tensor[] volumes, Tensor disp, float[] scales, int[] levels, "
      "int radius, Tensor? corr, Tensor? left, Tensor? right, int corr_levels) -> (Tensor[], Tensor[])");
}
