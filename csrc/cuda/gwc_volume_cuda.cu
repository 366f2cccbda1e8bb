// Group-wise correlation volume on CUDA (SPEC.md §1).
//
// Forward: one block per (b, g, h) image row and 64-pixel strip, looping over
// all disparities in tiles of 64 (correlation_tile.cuh) and writing each tile.
//
// Backward: the shared gathers of correlation_gather.cuh, reading the stored gV.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "../gwc_volume_checks.h"
#include "../output_tensor.h"
#include "correlation_gather.cuh"
#include "correlation_tile.cuh"
#include "staging.cuh"

namespace igev_ext {
namespace {

// 2-byte outputs: lanes wq and wq ^ 1 (the two 4-pixel halves of one 8-pixel run, same disparities)
// trade rows, so the even lane writes the even row of each pair and the odd lane the odd row, one
// 16-byte store each: half the store instructions of 8-byte row stores, which bound the bf16 forward
// (fp32 writes twice the bytes with as many instructions in 1.2x the time). `even_row` / `odd_row` are
// this lane's 4 pixels of rows j and j + 1; needs W % 8 == 0 and a 16-byte aligned volume; every lane
// of the warp must call it.
template <typename scalar_t>
__device__ __forceinline__ void store_row_pair(scalar_t* __restrict__ line, int64_t w_first,
                                               const Pack4<scalar_t>& even_row, const Pack4<scalar_t>& odd_row,
                                               bool write_even, bool write_odd, int64_t W, int64_t HW, int wq) {
  static_assert(sizeof(Pack4<scalar_t>) == sizeof(uint2), "2-byte scalars");
  const bool odd = wq & 1;
  const uint2 e = *reinterpret_cast<const uint2*>(&even_row), o = *reinterpret_cast<const uint2*>(&odd_row);
  const uint2 keep = odd ? o : e, give = odd ? e : o;
  uint2 got;
  got.x = __shfl_xor_sync(0xffffffffu, give.x, 1);
  got.y = __shfl_xor_sync(0xffffffffu, give.y, 1);
  const int64_t w_run = w_first - (odd ? 4 : 0);  // the run's first 4 pixels are the even lane's
  if ((odd ? write_odd : write_even) && w_run < W) {  // W % 8 == 0: the whole run is inside
    const uint4 run = odd ? make_uint4(got.x, got.y, keep.x, keep.y) : make_uint4(keep.x, keep.y, got.x, got.y);
    *reinterpret_cast<uint4*>(line + (odd ? HW : 0) + w_run) = run;
  }
}

template <typename scalar_t, typename acc_t>
__global__ void __launch_bounds__(kTileThreads)
    gwc_volume_forward_cuda_kernel(const scalar_t* __restrict__ left, const scalar_t* __restrict__ right,
                                   scalar_t* __restrict__ volume, int64_t C, int64_t H, int64_t W, int64_t D,
                                   int64_t G, acc_t inv_cg, bool vector, bool vector8) {
  __shared__ CorrelationTileStorage<acc_t> s;
  const int64_t h = blockIdx.x % H;  // blockIdx.x decodes to (b*G + g)*H + h
  const int64_t g = (blockIdx.x / H) % G;
  const int64_t b = blockIdx.x / (H * G);
  const int64_t w0 = int64_t(blockIdx.y) * kTileW;
  const TileThread t(threadIdx.x);
  const int64_t Cg = C / G, HW = H * W;
  const int64_t w_first = w0 + 4 * t.wq;
  const int64_t row = ((b * C + g * Cg) * H + h) * W;  // (b, g*Cg, h, 0)
  bool left_staged = false;

  for (int64_t d0 = 0; d0 < D; d0 += kTileD) {  // block-uniform
    acc_t acc[8][4];
    left_staged = correlation_tile(acc, s, left + row, right + row, Cg, HW, W, w0, d0, vector, left_staged);
    const int64_t d_first = d0 + 8 * t.dq;
    scalar_t* line = volume + (((b * G + g) * D + d_first) * H + h) * W;  // line (b, g, d_first, h, :)
    const auto output_row = [&](int j) {  // V is zero for w < d whatever the features hold (NaN too)
      Pack4<scalar_t> p;
#pragma unroll
      for (int k = 0; k < 4; ++k)
        p.v[k] = (w_first + k >= d_first + j) ? static_cast<scalar_t>(acc[j][k] * inv_cg) : scalar_t(0);
      return p;
    };
    if constexpr (sizeof(scalar_t) == 2) {
      if (vector8) {  // block-uniform
#pragma unroll
        for (int j = 0; j < 8; j += 2, line += 2 * HW)
          store_row_pair(line, w_first, output_row(j), output_row(j + 1), d_first + j < D, d_first + j + 1 < D, W,
                         HW, t.wq);
        continue;
      }
    }
#pragma unroll
    for (int j = 0; j < 8; ++j, line += HW)
      if (d_first + j < D && w_first < W) store4(line, w_first, output_row(j), W, vector);
  }
}

// gV of the gwc volume, read from the stored gradient [B, G, D, H, W].
template <typename scalar_t, typename acc_t>
struct StoredVolumeGradient {
  const scalar_t* grad;
  int64_t G, bins, H;
  bool vector;  // W % 4 == 0 and grad aligned: 4-wide loads
  static constexpr int kRows = 1;
  __device__ void load4_rows(acc_t (&v)[1][4], int64_t b, int64_t g, int64_t d, int64_t h, int64_t w,
                             int64_t W) const {
    load4_converted(v[0], grad + (((b * G + g) * bins + d) * H + h) * W + w, W - w, vector);
  }
};

at::Tensor gwc_volume_forward_cuda(const at::Tensor& left, const at::Tensor& right, int64_t max_disp,
                                   int64_t num_groups) {
  check_gwc_volume_inputs(left, right, max_disp, num_groups);
  TORCH_CHECK(left.is_cuda(), "gwc_volume (CUDA kernel): inputs must be CUDA tensors, got ", left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3);
  auto volume = empty_output({B, num_groups, max_disp, H, W}, left.options());
  if (volume.numel() == 0) return volume;
  const auto l = left.contiguous(), r = right.contiguous();
  const int64_t rows = B * num_groups * H, tiles_w = ceil_div(W, kTileW);
  check_cuda_grid(rows, tiles_w, 1, "gwc_volume");
  const dim3 grid(static_cast<unsigned>(rows), static_cast<unsigned>(tiles_w));
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_forward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const bool vector = W % 4 == 0 && aligned4(l.const_data_ptr(), l.element_size()) &&
                        aligned4(r.const_data_ptr(), r.element_size()) &&
                        aligned4(volume.const_data_ptr(), volume.element_size());
    const bool vector8 = vector && W % 8 == 0 && aligned4(volume.const_data_ptr(), 2 * volume.element_size());
    gwc_volume_forward_cuda_kernel<scalar_t, acc_t><<<grid, kTileThreads, 0, stream>>>(
        l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(), volume.mutable_data_ptr<scalar_t>(), C, H, W,
        max_disp, num_groups, acc_t(1) / static_cast<acc_t>(C / num_groups), vector, vector8);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return volume;
}

std::tuple<at::Tensor, at::Tensor> gwc_volume_backward_cuda(const at::Tensor& grad_volume, const at::Tensor& left,
                                                            const at::Tensor& right, int64_t max_disp,
                                                            int64_t num_groups) {
  check_gwc_volume_inputs(left, right, max_disp, num_groups);
  check_gwc_volume_grad(grad_volume, left, max_disp, num_groups);
  TORCH_CHECK(left.is_cuda(), "gwc_volume_backward (CUDA kernel): inputs must be CUDA tensors, got ", left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  auto grad_left = empty_output(left.sizes(), left.options());
  auto grad_right = empty_output(right.sizes(), right.options());
  if (grad_left.numel() == 0) return {grad_left, grad_right};
  const auto g = grad_volume.contiguous(), l = left.contiguous(), r = right.contiguous();
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_backward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const StoredVolumeGradient<scalar_t, acc_t> gradient{
        g.const_data_ptr<scalar_t>(), num_groups, max_disp, l.size(2),
        l.size(3) % 4 == 0 && aligned4(g.const_data_ptr(), g.element_size())};
    launch_correlation_gather<scalar_t, acc_t>(gradient, l, r, grad_left, grad_right, num_groups, stream,
                                               "gwc_volume_backward");
  });
  return {grad_left, grad_right};
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("gwc_volume", &gwc_volume_forward_cuda);
  m.impl("gwc_volume_backward", &gwc_volume_backward_cuda);
}

}  // namespace igev_ext
