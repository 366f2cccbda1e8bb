// Group-wise correlation volume on CUDA (docs/ops.md §1): its device code, then its host entries. The device code
// (everything above IGEV_EXT_DEVICE_CODE_ONLY) has no ATen in it, so tests/test_cuda_volume_kernels_emulated.py
// also runs it on the CPU (tests/cuda_emulation includes this file with IGEV_EXT_DEVICE_CODE_ONLY defined).
//
// Forward: one block per (b, g, h) image row and 64-pixel strip, looping over all disparities in
// tiles of 64 (correlation_tile.cuh) and writing each tile. Backward: the shared gathers of
// correlation_gather.cuh, reading the stored gV (StoredVolumeGradient).
#include <cstdint>

#include "correlation_tile.cuh"
#include "launch_grid.cuh"
#include "staging.cuh"

namespace igev_ext {
namespace {

// RowLayout::kPairs8, 2-byte outputs: lanes wq and wq ^ 1 (the two 4-pixel halves of one 8-pixel run, same
// disparities) trade rows, so the even lane writes the even row of each pair and the odd lane the odd row, one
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

// The forward's arguments: features [B, C, H, W] and the volume [B, G, D, H, W], contiguous.
template <typename scalar_t, typename acc_t>
struct GwcVolumeForwardParams {
  const scalar_t* __restrict__ left;
  const scalar_t* __restrict__ right;
  scalar_t* __restrict__ volume;
  int64_t C, H, W, D, G;
  acc_t inv_cg;  // 1 / (C / G): the group mean
};

// kLayout (dispatch_row_layout): the features' and the volume's row access.
template <typename scalar_t, typename acc_t, RowLayout kLayout>
__global__ void __launch_bounds__(kTileThreads)
    gwc_volume_forward_cuda_kernel(const GwcVolumeForwardParams<scalar_t, acc_t> params) {
  constexpr bool kVector = kLayout != RowLayout::kScalar;
  __shared__ CorrelationTileStorage<acc_t> s;
  const int64_t H = params.H, W = params.W, D = params.D, G = params.G;
  const int64_t h = blockIdx.x % H;  // blockIdx.x decodes to (b*G + g)*H + h
  const int64_t g = (blockIdx.x / H) % G;
  const int64_t b = blockIdx.x / (H * G);
  const int64_t w0 = int64_t(blockIdx.y) * kTileW;
  const TileThread t(threadIdx.x);
  const int64_t Cg = params.C / G, HW = H * W;
  const int64_t w_first = w0 + 4 * t.wq;
  const int64_t row = ((b * params.C + g * Cg) * H + h) * W;  // (b, g*Cg, h, 0)
  bool left_staged = false;

  for (int64_t d0 = 0; d0 < D; d0 += kTileD) {  // block-uniform
    acc_t acc[8][4];
    left_staged =
        correlation_tile(acc, s, params.left + row, params.right + row, Cg, HW, W, w0, d0, kVector, left_staged);
    const int64_t d_first = d0 + 8 * t.dq;
    scalar_t* line = params.volume + (((b * G + g) * D + d_first) * H + h) * W;  // line (b, g, d_first, h, :)
    const auto output_row = [&](int j) {  // V is zero for w < d whatever the features hold (NaN too)
      Pack4<scalar_t> out;
#pragma unroll
      for (int k = 0; k < 4; ++k)
        out.v[k] = (w_first + k >= d_first + j) ? static_cast<scalar_t>(acc[j][k] * params.inv_cg) : scalar_t(0);
      return out;
    };
    if constexpr (kLayout == RowLayout::kPairs8) {
#pragma unroll
      for (int j = 0; j < 8; j += 2, line += 2 * HW)
        store_row_pair(line, w_first, output_row(j), output_row(j + 1), d_first + j < D, d_first + j + 1 < D, W, HW,
                       t.wq);
    } else {
#pragma unroll
      for (int j = 0; j < 8; ++j, line += HW)
        if (d_first + j < D && w_first < W) store4(line, w_first, output_row(j), W, kVector);
    }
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

// Forward: a block of kTileThreads per (b, g, h) and 64-pixel strip; blockIdx.x decodes to (b*G + g)*H + h.
inline TileGrid gwc_forward_grid(int64_t B, int64_t G, int64_t H, int64_t W) {
  return {B * G * H, ceil_div(W, kTileW)};
}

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

#include "../gwc_volume.h"
#include "correlation_gather_launch.cuh"
#include "grid_check.h"
#include "staging.cuh"

namespace igev_ext {
namespace {

at::Tensor gwc_volume_forward_cuda(const at::Tensor& left, const at::Tensor& right, int64_t max_disp,
                                   int64_t num_groups) {
  check_gwc_volume_inputs(left, right, max_disp, num_groups);
  TORCH_CHECK(left.is_cuda(), "gwc_volume (CUDA kernel): inputs must be CUDA tensors, got ", left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return feature_volume_forward_host(
      gwc_volume_shape(left, max_disp, num_groups), left, right,
      [&](const at::Tensor& l, const at::Tensor& r, at::Tensor& volume) {
        const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
        const TileGrid grid = gwc_forward_grid(B, num_groups, H, W);
        check_cuda_grid(grid, "gwc_volume");
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_forward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          const GwcVolumeForwardParams<scalar_t, acc_t> params{
              l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(), volume.mutable_data_ptr<scalar_t>(), C, H,
              W, max_disp, num_groups, acc_t(1) / static_cast<acc_t>(C / num_groups)};
          const bool vector4 = W % 4 == 0 && aligned4(params.left, l.element_size()) &&
                               aligned4(params.right, r.element_size()) &&
                               aligned4(params.volume, volume.element_size());
          const bool pairs8 = W % 8 == 0 && aligned4(params.volume, 2 * volume.element_size());
          dispatch_row_layout<scalar_t>(vector4, pairs8, [&](auto layout) {
            gwc_volume_forward_cuda_kernel<scalar_t, acc_t, decltype(layout)::value>
                <<<grid.dims(), kTileThreads, 0, stream>>>(params);
            C10_CUDA_KERNEL_LAUNCH_CHECK();
          });
        });
      });
}

std::tuple<at::Tensor, at::Tensor> gwc_volume_backward_cuda(const at::Tensor& grad_volume, const at::Tensor& left,
                                                            const at::Tensor& right, int64_t max_disp,
                                                            int64_t num_groups) {
  check_gwc_volume_inputs(left, right, max_disp, num_groups);
  check_gwc_volume_grad(grad_volume, left, max_disp, num_groups);
  TORCH_CHECK(left.is_cuda(), "gwc_volume_backward (CUDA kernel): inputs must be CUDA tensors, got ", left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return gwc_volume_backward_host(
      grad_volume, left, right,
      [&](const at::Tensor& g, const at::Tensor& l, const at::Tensor& r, at::Tensor& grad_left,
          at::Tensor& grad_right) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_backward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          const StoredVolumeGradient<scalar_t, acc_t> gradient{
              g.const_data_ptr<scalar_t>(), num_groups, max_disp, l.size(2),
              l.size(3) % 4 == 0 && aligned4(g.const_data_ptr(), g.element_size())};
          launch_correlation_gather<scalar_t, acc_t>(gradient, l, r, grad_left, grad_right, num_groups, stream,
                                                     "gwc_volume_backward");
        });
      });
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("gwc_volume", &gwc_volume_forward_cuda);
  m.impl("gwc_volume_backward", &gwc_volume_backward_cuda);
}

}  // namespace igev_ext

#endif  // IGEV_EXT_DEVICE_CODE_ONLY
