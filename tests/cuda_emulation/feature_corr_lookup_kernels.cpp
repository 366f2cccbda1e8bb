// csrc/cuda/feature_corr_lookup_kernels.cuh run on the CPU in float64 with the launch geometry of
// feature_corr_lookup_cuda.cu, for tests/test_cuda_kernels_emulated.py (ctypes): the forward, dL and
// disparity kernels a thread after another, dR (a row's shared-memory sort, warp scans) with cooperative
// threads. Features [B, C, H, W] and [B, C, H, W2] with the strides given; shape: B, C, H, W, W2.
#include "emulation.h"

#include "feature_corr_lookup_kernels.cuh"

using namespace igev_ext;

namespace {
FeatureShape feature_shape(const int64_t* n) { return {n[0], n[1], n[2], n[3], n[4]}; }
FeatureStrides feature_strides(const int64_t* s) { return {s[0], s[1], s[2], s[3]}; }
}  // namespace

extern "C" {

void feature_corr_forward(const double* left, const int64_t* left_strides, const double* right,
                          const int64_t* right_strides, const int64_t* shape, const double* disp, int64_t levels,
                          int64_t radius, double* out) {
  const auto n = feature_shape(shape);
  emulate_launch(dim3(element_blocks(n.B * n.H * n.W)), kElementThreads,
                 feature_corr_lookup_forward_cuda_kernel<double, double>, left, right, feature_strides(left_strides),
                 feature_strides(right_strides), n, disp, levels, radius, out);
}

void feature_corr_backward(const double* grad, const double* left, const int64_t* left_strides, const double* right,
                           const int64_t* right_strides, const int64_t* shape, const double* disp, int64_t levels,
                           int64_t radius, double* grad_left, double* grad_right) {
  const auto n = feature_shape(shape);
  emulate_launch(pixel_grid(n.H * n.W, n.C, n.B), kElementThreads,
                 feature_corr_lookup_backward_left_cuda_kernel<double, double>, grad, right,
                 feature_strides(right_strides), n, disp, levels, radius, grad_left);
  emulate_cooperative_launch(feature_corr_right_grid(n), dim3(kRightThreads),
                             row_sort_bytes<double>(levels, n.W, n.W2, 2 * radius + 1),
                             feature_corr_lookup_backward_right_cuda_kernel<double, double>, grad, left,
                             feature_strides(left_strides), n, disp, levels, radius, grad_right);
}

void feature_corr_disp_backward(const double* grad, const double* left, const int64_t* left_strides,
                                const double* right, const int64_t* right_strides, const int64_t* shape,
                                const double* disp, int64_t levels, int64_t radius, double* grad_disp) {
  const auto n = feature_shape(shape);
  emulate_launch(dim3(element_blocks(n.B * n.H * n.W)), kElementThreads,
                 feature_corr_lookup_disp_backward_cuda_kernel<double, double>, grad, left, right,
                 feature_strides(left_strides), feature_strides(right_strides), n, disp, levels, radius, grad_disp);
}

}  // extern "C"
