// Context (convex) upsampling on CUDA (docs/ops.md §5): its device code, then its host entries. The device code
// (everything above IGEV_EXT_DEVICE_CODE_ONLY) has no ATen in it and its threads share nothing, so
// tests/test_cuda_kernels_emulated.py also runs it on the CPU (tests/cuda_emulation includes this file with
// IGEV_EXT_DEVICE_CODE_ONLY defined).
//
// A thread per fine pixel mixes the 3x3 neighbourhood of its coarse pixel (y / f, x / f) with
// its own 9 weights. Backward: a thread per weight element for dW, a thread per coarse pixel
// gathering the 9 fine blocks that read it for dD (fixed order, no atomics). Every kernel takes the factor f
// as its template kFactor (0: n.f at run time, dispatch_upsample_factor): the networks' f = 4 makes the
// fine-to-coarse divisions shifts and unrolls dD's f x f block loops, so that a thread's 16 loads of a block
// are in flight together (with a runtime f it waited on each in turn).
#include <cstdint>
#include <type_traits>

#include "grid_stride.cuh"

namespace igev_ext {
namespace {

struct UpsampleShape {
  int64_t B, h, w, H, W, f;
};

// fn(std::integral_constant<int, kFactor>): 4 (the networks') as a template constant, any other factor as 0 (run
// time).
template <typename F>
void dispatch_upsample_factor(int64_t f, F&& fn) {
  if (f == 4) {
    fn(std::integral_constant<int, 4>{});
  } else {
    fn(std::integral_constant<int, 0>{});
  }
}

template <int kFactor>
__device__ __forceinline__ int64_t upsample_factor(const UpsampleShape& n) {
  return kFactor > 0 ? kFactor : n.f;
}

// The coarse value weight k of a fine pixel of coarse pixel (i, j) reads: D[i + k/3 - 1, j + k%3 - 1], 0 outside.
template <typename scalar_t, typename acc_t>
__device__ __forceinline__ acc_t neighbour(const scalar_t* __restrict__ coarse, const UpsampleShape& n, int64_t i,
                                           int64_t j, int k) {
  const int64_t y = i + k / 3 - 1, x = j + k % 3 - 1;
  return (y < 0 || y >= n.h || x < 0 || x >= n.w) ? acc_t(0) : static_cast<acc_t>(coarse[y * n.w + x]);
}

// blockIdx.x * blockDim.x + threadIdx.x decodes to the fine pixel y * W + x, blockIdx.z to b.
template <typename scalar_t, typename acc_t, int kFactor>
__global__ void context_upsample_forward_cuda_kernel(const scalar_t* __restrict__ disp_low,
                                                     const scalar_t* __restrict__ weights, UpsampleShape n,
                                                     scalar_t* __restrict__ out) {
  const int64_t HW = n.H * n.W, p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  const int64_t f = upsample_factor<kFactor>(n), y = p / n.W, i = y / f, j = (p - y * n.W) / f;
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
template <typename scalar_t, typename acc_t, int kFactor>
__global__ void context_upsample_backward_weights_cuda_kernel(const scalar_t* __restrict__ grad,
                                                              const scalar_t* __restrict__ disp_low, UpsampleShape n,
                                                              scalar_t* __restrict__ grad_weights) {
  const int64_t HW = n.H * n.W, p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  const int k = static_cast<int>(blockIdx.y);
  const int64_t f = upsample_factor<kFactor>(n), y = p / n.W, i = y / f, j = (p - y * n.W) / f;
  IGEV_EXT_GRID_Z_LOOP(b, n.B) {
    grad_weights[(b * 9 + k) * HW + p] = static_cast<scalar_t>(
        static_cast<acc_t>(grad[b * HW + p]) * neighbour<scalar_t, acc_t>(disp_low + b * n.h * n.w, n, i, j, k));
  }
}

// grad_disp[b, 0, i, j]: coarse (i, j) is neighbour k of the fine block of coarse pixel (i - k/3 + 1, j - k%3 + 1);
// its terms are summed in the order (k, y, x).
template <typename scalar_t, typename acc_t, int kFactor>
__global__ void context_upsample_backward_disp_cuda_kernel(const scalar_t* __restrict__ grad,
                                                           const scalar_t* __restrict__ weights, UpsampleShape n,
                                                           scalar_t* __restrict__ grad_disp) {
  const int64_t hw = n.h * n.w, HW = n.H * n.W, q = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (q >= hw) return;
  const int64_t f = upsample_factor<kFactor>(n), i = q / n.w, j = q - i * n.w;
  IGEV_EXT_GRID_Z_LOOP(b, n.B) {
    acc_t sum = acc_t(0);
#pragma unroll
    for (int k = 0; k < 9; ++k) {
      const int64_t bi = i - k / 3 + 1, bj = j - k % 3 + 1;
      if (bi < 0 || bi >= n.h || bj < 0 || bj >= n.w) continue;
      const int64_t block = bi * f * n.W + bj * f;  // the block's first fine pixel
      const scalar_t* g = grad + b * HW + block;
      const scalar_t* wt = weights + (b * 9 + k) * HW + block;
#pragma unroll
      for (int64_t y = 0; y < f; ++y)
#pragma unroll
        for (int64_t x = 0; x < f; ++x)
          sum += static_cast<acc_t>(g[y * n.W + x]) * static_cast<acc_t>(wt[y * n.W + x]);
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

// The host entries, with ATen (left out where tests/cuda_emulation compiles the device code above).
#ifndef IGEV_EXT_DEVICE_CODE_ONLY
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "../context_upsample.h"
#include "grid_stride.cuh"

namespace igev_ext {
namespace {

UpsampleShape upsample_shape(const at::Tensor& disp_low, const at::Tensor& up_weights, int64_t f) {
  return {disp_low.size(0), disp_low.size(2), disp_low.size(3), up_weights.size(2), up_weights.size(3), f};
}

at::Tensor context_upsample_forward_cuda(const at::Tensor& disp_low, const at::Tensor& up_weights) {
  const int64_t f = check_context_upsample(disp_low, up_weights);
  const c10::cuda::CUDAGuard device_guard(disp_low.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return context_upsample_forward_host(
      disp_low, up_weights, [&](const at::Tensor& d, const at::Tensor& wt, at::Tensor& out) {
        const auto n = upsample_shape(d, wt, f);
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, d.scalar_type(), "context_upsample_forward_cuda",
                                        [&] {
          dispatch_upsample_factor(f, [&](auto factor) {
            context_upsample_forward_cuda_kernel<scalar_t, at::opmath_type<scalar_t>, decltype(factor)::value>
                <<<upsample_forward_grid(n), kElementThreads, 0, stream>>>(
                    d.const_data_ptr<scalar_t>(), wt.const_data_ptr<scalar_t>(), n, out.mutable_data_ptr<scalar_t>());
            C10_CUDA_KERNEL_LAUNCH_CHECK();
          });
        });
      });
}

std::tuple<at::Tensor, at::Tensor> context_upsample_backward_cuda(const at::Tensor& grad, const at::Tensor& disp_low,
                                                                  const at::Tensor& up_weights) {
  const int64_t f = check_context_upsample(disp_low, up_weights);
  check_context_upsample_grad(grad, up_weights);
  const c10::cuda::CUDAGuard device_guard(disp_low.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return context_upsample_backward_host(
      grad, disp_low, up_weights,
      [&](const at::Tensor& g, const at::Tensor& d, const at::Tensor& wt, at::Tensor& grad_disp,
          at::Tensor& grad_weights) {
        const auto n = upsample_shape(d, wt, f);
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, d.scalar_type(), "context_upsample_backward_cuda",
                                        [&] {
          using acc_t = at::opmath_type<scalar_t>;
          dispatch_upsample_factor(f, [&](auto factor) {
            context_upsample_backward_weights_cuda_kernel<scalar_t, acc_t, decltype(factor)::value>
                <<<upsample_weights_grid(n), kElementThreads, 0, stream>>>(
                    g.const_data_ptr<scalar_t>(), d.const_data_ptr<scalar_t>(), n,
                    grad_weights.mutable_data_ptr<scalar_t>());
            C10_CUDA_KERNEL_LAUNCH_CHECK();
            context_upsample_backward_disp_cuda_kernel<scalar_t, acc_t, decltype(factor)::value>
                <<<upsample_disp_grid(n), kElementThreads, 0, stream>>>(
                    g.const_data_ptr<scalar_t>(), wt.const_data_ptr<scalar_t>(), n,
                    grad_disp.mutable_data_ptr<scalar_t>());
            C10_CUDA_KERNEL_LAUNCH_CHECK();
          });
        });
      });
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("context_upsample", &context_upsample_forward_cuda);
  m.impl("context_upsample_backward", &context_upsample_backward_cuda);
}

}  // namespace igev_ext

#endif  // IGEV_EXT_DEVICE_CODE_ONLY
