// csrc/cuda/geometry_lookup_kernels.cuh run on the CPU in float64 with the launch geometry of
// geo_volume_lookup_cuda.cu and corr_lookup_cuda.cu, for tests/test_cuda_kernels_emulated.py (ctypes).
// Shapes and strides come as int64 arrays: volumes [B, C, D, H, W], correlations [B, H, W, W2].
#include "emulation.h"

#include "geometry_lookup_kernels.cuh"

using namespace igev_ext;

namespace {
VolumeShape volume_shape(const int64_t* n) { return {n[0], n[1], n[2], n[3], n[4]}; }
VolumeStrides volume_strides(const int64_t* s) { return {s[0], s[1], s[2], s[3], s[4]}; }
CorrShape corr_shape(const int64_t* n) { return {n[0], n[1], n[2], n[3]}; }
CorrStrides corr_strides(const int64_t* s) { return {s[0], s[1], s[2], s[3]}; }
LookupIterations<double> lookups(const double* const* grads, const double* const* disps, int count) {
  LookupIterations<double> iterations{};
  iterations.count = count;
  for (int k = 0; k < count; ++k) iterations.grad[k] = grads[k], iterations.disp[k] = disps[k];
  return iterations;
}
}  // namespace

extern "C" {

void volume_forward(const double* volume, const int64_t* shape, const int64_t* strides, const double* disp,
                    double scale, int64_t levels, int64_t radius, double* out) {
  emulate_launch(volume_forward_grid(volume_shape(shape)), kElementThreads,
                 geo_volume_lookup_forward_cuda_kernel<double, double>, volume, volume_strides(strides),
                 volume_shape(shape), disp, scale, levels, radius, out);
}

// `count` lookups (at most kMaxLookupIterations): grads[k] and disps[k], summed in that order.
void volume_backward(const double* const* grads, const double* const* disps, int count, const int64_t* shape,
                     double scale, int64_t levels, int64_t radius, double* grad_volume, int accumulate) {
  const auto kernel = accumulate ? geo_volume_lookup_backward_cuda_kernel<double, double, true>
                                 : geo_volume_lookup_backward_cuda_kernel<double, double, false>;
  emulate_launch(volume_backward_grid(volume_shape(shape)), kElementThreads, kernel, lookups(grads, disps, count),
                 volume_shape(shape), scale, levels, radius, grad_volume);
}

// The same sums by the line walk (for lines that fit it: volume_line_walk_fits), its threads cooperative for their
// shared memory.
void volume_line_backward(const double* const* grads, const double* const* disps, int count, const int64_t* shape,
                          double scale, int64_t levels, int64_t radius, double* grad_volume, int accumulate) {
  const auto kernel = accumulate ? geo_volume_lookup_backward_line_cuda_kernel<double, double, true>
                                 : geo_volume_lookup_backward_line_cuda_kernel<double, double, false>;
  emulate_cooperative_launch(volume_line_backward_grid(volume_shape(shape)), dim3(kLineThreads),
                             volume_line_shared_bytes<double>(shape[2], levels, radius), kernel, lookups(grads, disps, count),
                             volume_shape(shape), scale, levels, radius, grad_volume);
}

int volume_line_walk_fits_double(int64_t bins, int64_t levels, int64_t radius) {
  return volume_line_walk_fits<double>(bins, levels, radius);
}

void volume_disp_backward(const double* grad, const double* volume, const int64_t* shape, const int64_t* strides,
                          const double* disp, double scale, int64_t levels, int64_t radius, double* grad_disp) {
  emulate_launch(dim3(element_blocks(shape[0] * shape[3] * shape[4])), kElementThreads,
                 geo_volume_lookup_disp_backward_cuda_kernel<double, double>, grad, volume, volume_strides(strides),
                 volume_shape(shape), disp, scale, levels, radius, grad_disp);
}

void corr_forward(const double* corr, const int64_t* shape, const int64_t* strides, const double* disp,
                  int64_t levels, int64_t radius, double* out) {
  emulate_launch(corr_forward_grid(corr_shape(shape)), kElementThreads,
                 corr_lookup_forward_cuda_kernel<double, double>, corr, corr_strides(strides), corr_shape(shape), disp,
                 levels, radius, out);
}

// `count` lookups (at most kMaxLookupIterations): grads[k] and disps[k], summed in that order; a warp's lanes are
// cooperative for its barriers.
void corr_backward(const double* const* grads, const double* const* disps, int count, const int64_t* shape,
                   int64_t levels, int64_t radius, double* grad_corr, int accumulate) {
  const auto kernel = accumulate ? corr_lookup_backward_cuda_kernel<double, double, true>
                                 : corr_lookup_backward_cuda_kernel<double, double, false>;
  emulate_cooperative_launch(corr_backward_grid(corr_shape(shape)), dim3(kCorrGradThreads), 0, kernel,
                             lookups(grads, disps, count), corr_shape(shape), levels, radius, grad_corr);
}

void corr_disp_backward(const double* grad, const double* corr, const int64_t* shape, const int64_t* strides,
                        const double* disp, int64_t levels, int64_t radius, double* grad_disp) {
  emulate_launch(dim3(element_blocks(shape[0] * shape[1] * shape[2])), kElementThreads,
                 corr_lookup_disp_backward_cuda_kernel<double, double>, grad, corr, corr_strides(strides),
                 corr_shape(shape), disp, levels, radius, grad_disp);
}

}  // extern "C"
