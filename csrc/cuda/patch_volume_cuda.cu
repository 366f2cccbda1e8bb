// Adaptive patch-matching volume on CUDA (SPEC.md §2):
//   out[b,o,j,h,w] = sum_{c<G} sum_{t<k} W[o,c,t] * V[b,c,k*j+t,h,w],
// with V the group-wise correlation volume of max_disp = k * J bins, recomputed
// from the features wherever it is needed and never stored.
//
// Forward: one thread per output pixel (b, j, h, w) and up to 8 output
// channels; feature reads are coalesced along w and served mostly by L1/L2.
// Backward: dL, dR by the shared gathers (correlation_gather.cuh), with gV
// formed on the fly as sum_o W[o,c,d%k] * gOut[o][d/k]; dW per image row by a
// fixed-order block reduction into per-row partials, then summed over rows by
// at::sum (deterministic).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros_like.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "../output_tensor.h"
#include "../patch_volume_checks.h"
#include "correlation_gather.cuh"
#include "staging.cuh"

namespace igev_ext {
namespace {

constexpr int kOutputChunk = 8;  // output channels per thread (IGEV++ has 8)
constexpr int kForwardThreads = 128;
constexpr int kWeightGradThreads = 256;

// V[b,c,d,h,w] for w >= d, summed over the group's channels in a fixed order.
template <typename scalar_t, typename acc_t>
__device__ __forceinline__ acc_t correlation(const scalar_t* __restrict__ left, const scalar_t* __restrict__ right,
                                             int64_t b, int64_t c, int64_t d, int64_t h, int64_t w, int64_t C,
                                             int64_t Cg, int64_t H, int64_t W, acc_t inv_cg) {
  const int64_t HW = H * W, row = ((b * C + c * Cg) * H + h) * W;  // (b, c*Cg, h, 0)
  const scalar_t* l = left + row + w;
  const scalar_t* r = right + row + w - d;
  acc_t sum = acc_t(0);
  for (int64_t ch = 0; ch < Cg; ++ch) sum += static_cast<acc_t>(l[ch * HW]) * static_cast<acc_t>(r[ch * HW]);
  return sum * inv_cg;
}

template <typename scalar_t, typename acc_t>
__global__ void __launch_bounds__(kForwardThreads)
    patch_volume_forward_cuda_kernel(const scalar_t* __restrict__ left, const scalar_t* __restrict__ right,
                                     const acc_t* __restrict__ weight, scalar_t* __restrict__ out, int64_t C,
                                     int64_t H, int64_t W, int64_t G, int64_t O, int64_t J, int64_t k,
                                     acc_t inv_cg) {
  const int64_t chunks = ceil_div(O, kOutputChunk);
  const int64_t o0 = (blockIdx.x % chunks) * kOutputChunk;  // blockIdx.x decodes to (b*H + h)*chunks + chunk
  const int64_t h = (blockIdx.x / chunks) % H;
  const int64_t b = blockIdx.x / (chunks * H);
  const int64_t w = int64_t(blockIdx.y) * kForwardThreads + threadIdx.x;
  const int64_t j = blockIdx.z;
  if (w >= W) return;
  const int64_t Cg = C / G;

  acc_t acc[kOutputChunk];
#pragma unroll
  for (int o = 0; o < kOutputChunk; ++o) acc[o] = acc_t(0);
  for (int64_t c = 0; c < G; ++c) {
    for (int64_t t = 0; t < k; ++t) {
      const int64_t d = j * k + t;
      if (d > w) break;  // V is zero for w < d
      const acc_t v = correlation(left, right, b, c, d, h, w, C, Cg, H, W, inv_cg);
#pragma unroll
      for (int o = 0; o < kOutputChunk; ++o)
        if (o0 + o < O) acc[o] += weight[((o0 + o) * G + c) * k + t] * v;
    }
  }
#pragma unroll
  for (int o = 0; o < kOutputChunk; ++o)
    if (o0 + o < O) out[(((b * O + o0 + o) * J + j) * H + h) * W + w] = static_cast<scalar_t>(acc[o]);
}

// dW partials of one image row (b, h): partials[row][o][c][t] = sum_{j,w} gOut[b,o,j,h,w] * V[b,c,kj+t,h,w].
template <typename scalar_t, typename acc_t>
__global__ void __launch_bounds__(kWeightGradThreads)
    patch_volume_weight_grad_cuda_kernel(const scalar_t* __restrict__ grad, const scalar_t* __restrict__ left,
                                         const scalar_t* __restrict__ right, acc_t* __restrict__ partials, int64_t C,
                                         int64_t H, int64_t W, int64_t G, int64_t O, int64_t J, int64_t k,
                                         acc_t inv_cg) {
  __shared__ acc_t s_sum[kOutputChunk][kWeightGradThreads];
  const int64_t row = blockIdx.x;  // b*H + h
  const int64_t b = row / H, h = row % H, Cg = C / G;
  const int tid = threadIdx.x;
  for (int64_t o0 = 0; o0 < O; o0 += kOutputChunk) {
    for (int64_t c = 0; c < G; ++c) {
      for (int64_t t = 0; t < k; ++t) {
        acc_t p[kOutputChunk];
#pragma unroll
        for (int o = 0; o < kOutputChunk; ++o) p[o] = acc_t(0);
        for (int64_t w = tid; w < W; w += kWeightGradThreads) {
          for (int64_t j = 0; j < J; ++j) {
            const int64_t d = j * k + t;
            if (d > w) break;
            const acc_t v = correlation(left, right, b, c, d, h, w, C, Cg, H, W, inv_cg);
#pragma unroll
            for (int o = 0; o < kOutputChunk; ++o)
              if (o0 + o < O) p[o] += static_cast<acc_t>(grad[(((b * O + o0 + o) * J + j) * H + h) * W + w]) * v;
          }
        }
#pragma unroll
        for (int o = 0; o < kOutputChunk; ++o) s_sum[o][tid] = p[o];
        __syncthreads();
        for (int stride = kWeightGradThreads / 2; stride > 0; stride /= 2) {  // fixed-order tree
          if (tid < stride)
#pragma unroll
            for (int o = 0; o < kOutputChunk; ++o) s_sum[o][tid] += s_sum[o][tid + stride];
          __syncthreads();
        }
        if (tid == 0)
          for (int o = 0; o < kOutputChunk && o0 + o < O; ++o)
            partials[((row * O + o0 + o) * G + c) * k + t] = s_sum[o][0];
        __syncthreads();
      }
    }
  }
}

// gV[b,c,d,h,w] of the implicit volume: sum_o W[o,c,d%k] * gOut[b,o,d/k,h,w].
template <typename scalar_t, typename acc_t>
struct PatchVolumeGradient {
  const scalar_t* grad;
  const acc_t* weight;
  int64_t O, G, J, k, H, bins;
  bool vector;  // W % 4 == 0 and grad aligned: 4-wide loads
  __device__ void load4(acc_t* v, int64_t b, int64_t c, int64_t d, int64_t h, int64_t w, int64_t W) const {
    const int64_t j = d / k, t = d % k;
    acc_t sum[4] = {acc_t(0), acc_t(0), acc_t(0), acc_t(0)};
    for (int64_t o = 0; o < O; ++o) {
      acc_t g[4] = {acc_t(0), acc_t(0), acc_t(0), acc_t(0)};
      load4_converted(g, grad + (((b * O + o) * J + j) * H + h) * W + w, W - w, vector);
      const acc_t wt = weight[(o * G + c) * k + t];
#pragma unroll
      for (int i = 0; i < 4; ++i) sum[i] += wt * g[i];
    }
#pragma unroll
    for (int i = 0; i < 4; ++i) v[i] = sum[i];
  }
};

at::Tensor patch_volume_forward_cuda(const at::Tensor& left, const at::Tensor& right, const at::Tensor& weight,
                                     int64_t max_disp, int64_t num_groups) {
  check_patch_volume_inputs(left, right, weight, max_disp, num_groups);
  TORCH_CHECK(left.is_cuda(), "patch_volume (CUDA kernel): inputs must be CUDA tensors, got ", left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  const auto w3 = patch_weight_3d(weight);
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3);
  const int64_t O = w3.size(0), k = w3.size(2), J = max_disp / k;
  auto out = empty_output({B, O, J, H, W}, left.options());
  if (out.numel() == 0) return out;
  const auto l = left.contiguous(), r = right.contiguous();
  const int64_t blocks_x = B * H * ceil_div(O, kOutputChunk), tiles_w = ceil_div(W, kForwardThreads);
  check_cuda_grid(blocks_x, tiles_w, J, "patch_volume");
  const dim3 grid(static_cast<unsigned>(blocks_x), static_cast<unsigned>(tiles_w), static_cast<unsigned>(J));
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "patch_volume_forward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const auto wt = w3.to(c10::CppTypeToScalarType<acc_t>::value).contiguous();
    patch_volume_forward_cuda_kernel<scalar_t, acc_t><<<grid, kForwardThreads, 0, stream>>>(
        l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(), wt.const_data_ptr<acc_t>(),
        out.mutable_data_ptr<scalar_t>(), C, H, W, num_groups, O, J, k, acc_t(1) / static_cast<acc_t>(C / num_groups));
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return out;
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> patch_volume_backward_cuda(
    const at::Tensor& grad, const at::Tensor& left, const at::Tensor& right, const at::Tensor& weight,
    int64_t max_disp, int64_t num_groups) {
  check_patch_volume_inputs(left, right, weight, max_disp, num_groups);
  TORCH_CHECK(left.is_cuda(), "patch_volume_backward (CUDA kernel): inputs must be CUDA tensors, got ",
              left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  const auto w3 = patch_weight_3d(weight);
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3);
  const int64_t O = w3.size(0), k = w3.size(2), J = max_disp / k;
  check_patch_volume_grad(grad, left, weight, max_disp);
  auto grad_left = empty_output(left.sizes(), left.options());
  auto grad_right = empty_output(right.sizes(), right.options());
  at::Tensor grad_weight;
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(), "patch_volume_backward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const auto wt = w3.to(c10::CppTypeToScalarType<acc_t>::value).contiguous();
    if (grad_left.numel() == 0) {
      grad_weight = at::zeros_like(weight, weight.options().memory_format(at::MemoryFormat::Contiguous));
      return;
    }
    const auto g = grad.contiguous(), l = left.contiguous(), r = right.contiguous();
    const PatchVolumeGradient<scalar_t, acc_t> gradient{
        g.const_data_ptr<scalar_t>(), wt.const_data_ptr<acc_t>(), O, num_groups, J, k, H, max_disp,
        W % 4 == 0 && aligned4(g.const_data_ptr(), g.element_size())};
    launch_correlation_gather<scalar_t, acc_t>(gradient, l, r, grad_left, grad_right, num_groups, stream,
                                               "patch_volume_backward");
    auto partials = at::empty({B * H, O, num_groups, k}, wt.options());
    check_cuda_grid(B * H, 1, 1, "patch_volume_backward");
    patch_volume_weight_grad_cuda_kernel<scalar_t, acc_t><<<static_cast<unsigned>(B * H), kWeightGradThreads, 0,
                                                            stream>>>(
        g.const_data_ptr<scalar_t>(), l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(),
        partials.mutable_data_ptr<acc_t>(), C, H, W, num_groups, O, J, k, acc_t(1) / static_cast<acc_t>(C / num_groups));
    C10_CUDA_KERNEL_LAUNCH_CHECK();
    grad_weight = partials.sum(0).to(weight.scalar_type()).reshape(weight.sizes());
  });
  return {grad_left, grad_right, grad_weight};
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("patch_volume", &patch_volume_forward_cuda);
  m.impl("patch_volume_backward", &patch_volume_backward_cuda);
}

}  // namespace igev_ext
