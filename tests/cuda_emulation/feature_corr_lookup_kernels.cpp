// csrc/cuda/feature_corr_lookup_cuda.cu's device code run on the CPU, in float64 and with bfloat16 features, with the
// launch geometry of feature_corr_lookup_cuda.cu, for tests/test_cuda_kernels_emulated.py (ctypes): the forward, dL and
// disparity kernels a thread after another, dR (a row's shared-memory sort, warp scans) with cooperative
// threads. Features [B, C, H, W] and [B, C, H, W2] with the strides given; shape: B, C, H, W, W2.
#include "emulation.h"

#include "bfloat16.h"
#include "feature_corr_lookup_cuda.cu"  // its device code: IGEV_EXT_DEVICE_CODE_ONLY

using namespace igev_ext;

namespace {
FeatureShape feature_shape(const int64_t* n) { return {n[0], n[1], n[2], n[3], n[4]}; }
FeatureStrides feature_strides(const int64_t* s) { return {s[0], s[1], s[2], s[3]}; }

template <typename scalar_t, typename acc_t>
void forward(const scalar_t* left, const int64_t* left_strides, const scalar_t* right, const int64_t* right_strides,
             const int64_t* shape, const acc_t* disp, int64_t levels, int64_t radius, acc_t* out) {
  const auto n = feature_shape(shape);
  emulate_launch(dim3(element_blocks(n.B * n.H * n.W)), kElementThreads,
                 feature_corr_lookup_forward_cuda_kernel<scalar_t, acc_t>, left, right, feature_strides(left_strides),
                 feature_strides(right_strides), n, disp, levels, radius, out);
}

template <typename scalar_t, typename acc_t>
void backward(const acc_t* grad, const scalar_t* left, const int64_t* left_strides, const scalar_t* right,
              const int64_t* right_strides, const int64_t* shape, const acc_t* disp, int64_t levels, int64_t radius,
              scalar_t* grad_left, scalar_t* grad_right) {
  const auto n = feature_shape(shape);
  emulate_launch(pixel_grid(n.H * n.W, n.C, n.B), kElementThreads,
                 feature_corr_lookup_backward_left_cuda_kernel<scalar_t, acc_t>, grad, right,
                 feature_strides(right_strides), n, disp, levels, radius, grad_left);
  emulate_cooperative_launch(feature_corr_right_grid(n), dim3(kRightThreads),
                             row_sort_bytes<acc_t>(levels, n.W, n.W2, 2 * radius + 1),
                             feature_corr_lookup_backward_right_cuda_kernel<scalar_t, acc_t>, grad, left,
                             feature_strides(left_strides), n, disp, levels, radius, grad_right);
}

template <typename scalar_t, typename acc_t>
void disp_backward(const acc_t* grad, const scalar_t* left, const int64_t* left_strides, const scalar_t* right,
                   const int64_t* right_strides, const int64_t* shape, const acc_t* disp, int64_t levels,
                   int64_t radius, acc_t* grad_disp) {
  const auto n = feature_shape(shape);
  emulate_launch(dim3(element_blocks(n.B * n.H * n.W)), kElementThreads,
                 feature_corr_lookup_disp_backward_cuda_kernel<scalar_t, acc_t>, grad, left, right,
                 feature_strides(left_strides), feature_strides(right_strides), n, disp, levels, radius, grad_disp);
}

}  // namespace

extern "C" {

// Features in scalar_t, the disparity, the lookup and its gradient in acc_t (fp32 for 2-byte features).
#define IGEV_EXT_FEATURE_CORR_ENTRIES(suffix, scalar_t, acc_t)                                                      \
  void feature_corr_forward_##suffix(const scalar_t* left, const int64_t* left_strides, const scalar_t* right,      \
                                     const int64_t* right_strides, const int64_t* shape, const acc_t* disp,         \
                                     int64_t levels, int64_t radius, acc_t* out) {                                   \
    forward(left, left_strides, right, right_strides, shape, disp, levels, radius, out);                            \
  }                                                                                                                 \
  void feature_corr_backward_##suffix(const acc_t* grad, const scalar_t* left, const int64_t* left_strides,         \
                                      const scalar_t* right, const int64_t* right_strides, const int64_t* shape,    \
                                      const acc_t* disp, int64_t levels, int64_t radius, scalar_t* grad_left,       \
                                      scalar_t* grad_right) {                                                       \
    backward(grad, left, left_strides, right, right_strides, shape, disp, levels, radius, grad_left, grad_right);   \
  }                                                                                                                 \
  void feature_corr_disp_backward_##suffix(const acc_t* grad, const scalar_t* left, const int64_t* left_strides,    \
                                           const scalar_t* right, const int64_t* right_strides,                     \
                                           const int64_t* shape, const acc_t* disp, int64_t levels, int64_t radius, \
                                           acc_t* grad_disp) {                                                      \
    disp_backward(grad, left, left_strides, right, right_strides, shape, disp, levels, radius, grad_disp);          \
  }

IGEV_EXT_FEATURE_CORR_ENTRIES(f64, double, double)
IGEV_EXT_FEATURE_CORR_ENTRIES(bf16, BFloat16, float)

}  // extern "C"
