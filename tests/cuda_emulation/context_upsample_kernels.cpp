// csrc/cuda/context_upsample_cuda.cu's device code run on the CPU in float64 with the launch geometry of
// context_upsample_cuda.cu, for tests/test_cuda_kernels_emulated.py (ctypes). shape: B, h, w (coarse),
// H, W (fine), f; tensors contiguous, as the host entries pass them.
#include "emulation.h"

#include "context_upsample_cuda.cu"  // its device code: IGEV_EXT_DEVICE_CODE_ONLY

using namespace igev_ext;

namespace {
UpsampleShape upsample_shape(const int64_t* n) { return {n[0], n[1], n[2], n[3], n[4], n[5]}; }
}  // namespace

extern "C" {

void upsample_forward(const double* disp_low, const double* weights, const int64_t* shape, double* out) {
  const auto n = upsample_shape(shape);
  dispatch_upsample_factor(n.f, [&](auto factor) {
    constexpr int kFactor = decltype(factor)::value;
    emulate_launch(upsample_forward_grid(n), kElementThreads,
                   context_upsample_forward_cuda_kernel<double, double, kFactor>, disp_low, weights, n, out);
  });
}

void upsample_backward(const double* grad, const double* disp_low, const double* weights, const int64_t* shape,
                       double* grad_disp, double* grad_weights) {
  const auto n = upsample_shape(shape);
  dispatch_upsample_factor(n.f, [&](auto factor) {
    constexpr int kFactor = decltype(factor)::value;
    emulate_launch(upsample_weights_grid(n), kElementThreads,
                   context_upsample_backward_weights_cuda_kernel<double, double, kFactor>, grad, disp_low, n,
                   grad_weights);
    emulate_launch(upsample_disp_grid(n), kElementThreads,
                   context_upsample_backward_disp_cuda_kernel<double, double, kFactor>, grad, weights, n, grad_disp);
  });
}

}  // extern "C"
