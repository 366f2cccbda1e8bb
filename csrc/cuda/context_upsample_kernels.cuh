// Device code of the context (convex) upsampling (docs/ops.md §5), included by
// context_upsample_cuda.cu; free of ATen, and its threads share nothing, so
// tests/test_cuda_kernels_emulated.py also runs it on the CPU.
//
// A thread per fine pixel mixes the 3x3 neighbourhood of its coarse pixel (y / f, x / f) with
// its own 9 weights. Backward: a thread per weight element for dW, a thread per coarse pixel
// gathering the 9 fine blocks that read it for dD (fixed order, no atomics).
#pragma once

#include <cstdint>

#include "grid_stride.cuh"

namespace igev_ext {
namespace {

struct UpsampleShape {
  int64_t B, h, w, H, W, f;
};

// The coarse value weight k of a fine pixel of coarse pixel (i, j) reads: D[i + k/3 - 1, j + k%3 - 1], 0 outside.
template <typename scalar_t, typename acc_t>
__device__ __forceinline__ acc_t neighbour(const scalar_t* __restrict__ coarse, const UpsampleShape& n, int64_t i,
                                           int64_t j, int k) {
  const int64_t y = i + k / 3 - 1, x = j + k % 3 - 1;
  return (y < 0 || y >= n.h || x < 0 || x >= n.w) ? acc_t(0) : static_cast<acc_t>(coarse[y * n.w + x]);
}

// blockIdx.x * blockDim.x + threadIdx.x decodes to the fine pixel y * W + x, blockIdx.z to b.
template <typename scalar_t, typename acc_t>
__global__ void context_upsample_forward_cuda_kernel(const scalar_t* __restrict__ disp_low,
                                                     const scalar_t* __restrict__ weights, UpsampleShape n,
                                                     scalar_t* __restrict__ out) {
  const int64_t HW = n.H * n.W, p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  const int64_t i = (p / n.W) / n.f, j = (p % n.W) / n.f;
  IGEV_EXT_GRID_Z_LOOP(b, n.B) {
    const scalar_t* coarse = disp_low + b * n.h * n.w;
    acc_t sum = acc_t(0);
#pragma unroll
    for (int k = 0; k < 9; ++k)
      sum += static_cast<acc_t>(weights[(b * 9 + k) * HW + p]) * neighbour<scalar_t, acc_t>(coarse, n, i, j, k);
    out[b * HW + p] = static_cast<scalar_t>(sum);
  }
}

// grad_weights[b, k, y, x] = grad[b, 0, y, x] * neighbour k; blockIdx.y decodes to k, blockIdx.z to b.
template <typename scalar_t, typename acc_t>
__global__ void context_upsample_backward_weights_cuda_kernel(const scalar_t* __restrict__ grad,
                                                              const scalar_t* __restrict__ disp_low, UpsampleShape n,
                                                              scalar_t* __restrict__ grad_weights) {
  const int64_t HW = n.H * n.W, p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  const int k = static_cast<int>(blockIdx.y);
  const int64_t i = (p / n.W) / n.f, j = (p % n.W) / n.f;
  IGEV_EXT_GRID_Z_LOOP(b, n.B) {
    grad_weights[(b * 9 + k) * HW + p] = static_cast<scalar_t>(
        static_cast<acc_t>(grad[b * HW + p]) * neighbour<scalar_t, acc_t>(disp_low + b * n.h * n.w, n, i, j, k));
  }
}

// grad_disp[b, 0, i, j]: coarse (i, j) is neighbour k of the fine block of coarse pixel (i - k/3 + 1, j - k%3 + 1).
template <typename scalar_t, typename acc_t>
__global__ void context_upsample_backward_disp_cuda_kernel(const scalar_t* __restrict__ grad,
                                                           const scalar_t* __restrict__ weights, UpsampleShape n,
                                                           scalar_t* __restrict__ grad_disp) {
  const int64_t hw = n.h * n.w, HW = n.H * n.W, q = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (q >= hw) return;
  const int64_t i = q / n.w, j = q % n.w;
  IGEV_EXT_GRID_Z_LOOP(b, n.B) {
    acc_t sum = acc_t(0);
    for (int k = 0; k < 9; ++k) {
      const int64_t bi = i - k / 3 + 1, bj = j - k % 3 + 1;
      if (bi < 0 || bi >= n.h || bj < 0 || bj >= n.w) continue;
      for (int64_t y = bi * n.f; y < (bi + 1) * n.f; ++y)
        for (int64_t x = bj * n.f; x < (bj + 1) * n.f; ++x)
          sum += static_cast<acc_t>(grad[b * HW + y * n.W + x]) *
                 static_cast<acc_t>(weights[(b * 9 + k) * HW + y * n.W + x]);
    }
    grad_disp[b * hw + q] = static_cast<scalar_t>(sum);
  }
}

// Launch geometry (kElementThreads a block): forward and dW over the fine pixels (dW: y over the 9
// weights), dD over the coarse ones.
inline dim3 upsample_forward_grid(const UpsampleShape& n) { return pixel_grid(n.H * n.W, 1, n.B); }
inline dim3 upsample_weights_grid(const UpsampleShape& n) { return pixel_grid(n.H * n.W, 9, n.B); }
inline dim3 upsample_disp_grid(const UpsampleShape& n) { return pixel_grid(n.h * n.w, 1, n.B); }

}  // namespace
}  // namespace igev_ext
