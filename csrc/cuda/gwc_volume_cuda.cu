// Group-wise correlation volume on CUDA (SPEC.md §1).
//
// Forward: one block per (b, g, h) image row and a 128-pixel x 64-disparity
// output tile. Feature rows are staged in shared memory in the accumulation
// type; each thread owns 4 consecutive pixels x 8 consecutive disparities, so
// the right-feature values it needs form one 11-wide diagonal window that it
// reads with three aligned 16-byte loads per channel (reuse along the diagonal
// w - d is what keeps shared-memory traffic below the output write stream).
//
// Backward: two gathers of the same shape, out[c][x] = sum_d G[d][x] * S[c][x -+ d]:
//   dL: G[d][x] = gV[d][x],   S = right, index x - d;
//   dR: G[d][x] = gV[d][x+d], S = left,  index x + d (the gradient tile is
//       staged skewed, so the diagonal becomes a column).
// Each output element is summed in a fixed order by one thread: deterministic,
// no atomics.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include <limits>

#include "../gwc_volume_checks.h"
#include "../output_tensor.h"

namespace igev_ext {
namespace {

constexpr int kForwardTileW = 128;   // 32 lanes x 4 pixels
constexpr int kForwardTileD = 64;    // 8 warps x 8 disparities
constexpr int kForwardChunkC = 16;   // channels staged per pass
constexpr int kForwardThreads = 256;

constexpr int kBackwardTileW = 128;  // one pixel per thread along x
constexpr int kBackwardChunkD = 16;  // disparities staged per pass
constexpr int kBackwardChunkC = 16;  // channels per block: blockDim.y threads x 4 channels
constexpr int kBackwardChannelsPerThread = 4;

template <typename scalar_t>
struct alignas(4 * sizeof(scalar_t)) Pack4 {
  scalar_t v[4];
};

template <typename acc_t>
__device__ __forceinline__ void load4(acc_t* dst, const acc_t* src) {
  const Pack4<acc_t> p = *reinterpret_cast<const Pack4<acc_t>*>(src);
#pragma unroll
  for (int k = 0; k < 4; ++k) dst[k] = p.v[k];
}

template <typename scalar_t, typename acc_t>
__global__ void __launch_bounds__(kForwardThreads)
    gwc_volume_forward_cuda_kernel(const scalar_t* __restrict__ left, const scalar_t* __restrict__ right,
                                   scalar_t* __restrict__ volume, int64_t C, int64_t H, int64_t W, int64_t D,
                                   int64_t G, acc_t inv_cg, bool vector_store) {
  __shared__ __align__(32) acc_t s_left[kForwardChunkC][kForwardTileW];
  // s_right[.][x] holds right-feature pixel r_start + x.
  __shared__ __align__(32) acc_t s_right[kForwardChunkC][kForwardTileW + kForwardTileD];

  const int64_t h = blockIdx.x % H;  // blockIdx.x decodes to (b*G + g)*H + h
  const int64_t g = (blockIdx.x / H) % G;
  const int64_t b = blockIdx.x / (H * G);
  const int64_t w0 = int64_t(blockIdx.y) * kForwardTileW;
  const int64_t d0 = int64_t(blockIdx.z) * kForwardTileD;
  const int lane = threadIdx.x % 32, warp = threadIdx.x / 32;
  const int64_t Cg = C / G, HW = H * W;
  const int64_t w_first = w0 + 4 * lane;  // this thread: pixels w_first + k, k < 4
  const int64_t d_first = d0 + 8 * warp;  // and disparities d_first + j, j < 8

  acc_t acc[8][4];
#pragma unroll
  for (int j = 0; j < 8; ++j)
#pragma unroll
    for (int k = 0; k < 4; ++k) acc[j][k] = acc_t(0);

  // A tile whose every pixel has w < d is all zeros: skip the loads.
  if (w0 + kForwardTileW - 1 >= d0) {
    const int64_t r_start = w0 - d0 - kForwardTileD;
    const scalar_t* left_row = left + ((b * C + g * Cg) * H + h) * W;  // (b, g*Cg, h, 0)
    const scalar_t* right_row = right + ((b * C + g * Cg) * H + h) * W;
    // Window base: s_right[rb + i] is right pixel w_first - d_first - 8 + i.
    const int rb = 4 * lane - 8 * warp + kForwardTileD - 8;
    for (int64_t c0 = 0; c0 < Cg; c0 += kForwardChunkC) {
      const int nc = static_cast<int>(::min(static_cast<int64_t>(kForwardChunkC), Cg - c0));
      for (int i = threadIdx.x; i < nc * kForwardTileW; i += kForwardThreads) {
        const int cc = i / kForwardTileW, x = i % kForwardTileW;
        const int64_t w = w0 + x;
        s_left[cc][x] = w < W ? static_cast<acc_t>(left_row[(c0 + cc) * HW + w]) : acc_t(0);
      }
      for (int i = threadIdx.x; i < nc * (kForwardTileW + kForwardTileD); i += kForwardThreads) {
        const int cc = i / (kForwardTileW + kForwardTileD), x = i % (kForwardTileW + kForwardTileD);
        const int64_t w = r_start + x;
        s_right[cc][x] = (w >= 0 && w < W) ? static_cast<acc_t>(right_row[(c0 + cc) * HW + w]) : acc_t(0);
      }
      __syncthreads();
      for (int cc = 0; cc < nc; ++cc) {
        acc_t l[4], r[12];
        load4(l, &s_left[cc][4 * lane]);
        load4(r, &s_right[cc][rb]);
        load4(r + 4, &s_right[cc][rb + 4]);
        load4(r + 8, &s_right[cc][rb + 8]);
#pragma unroll
        for (int j = 0; j < 8; ++j)
#pragma unroll
          for (int k = 0; k < 4; ++k) acc[j][k] += l[k] * r[k - j + 8];  // right pixel w - d
      }
      __syncthreads();
    }
  }

  for (int j = 0; j < 8; ++j) {
    const int64_t d = d_first + j;
    if (d >= D || w_first >= W) break;
    scalar_t* out = volume + (((b * G + g) * D + d) * H + h) * W;  // line (b, g, d, h, :)
    Pack4<scalar_t> p;
#pragma unroll
    for (int k = 0; k < 4; ++k)
      p.v[k] = (w_first + k >= d) ? static_cast<scalar_t>(acc[j][k] * inv_cg) : scalar_t(0);
    if (vector_store) {
      *reinterpret_cast<Pack4<scalar_t>*>(out + w_first) = p;
    } else {
#pragma unroll
      for (int k = 0; k < 4; ++k)
        if (w_first + k < W) out[w_first + k] = p.v[k];
    }
  }
}

template <typename scalar_t, typename acc_t, bool kGradRight>
__global__ void __launch_bounds__(kBackwardTileW* kBackwardChunkC / kBackwardChannelsPerThread)
    gwc_volume_backward_cuda_kernel(const scalar_t* __restrict__ grad_volume, const scalar_t* __restrict__ source,
                                    scalar_t* __restrict__ grad_out, int64_t C, int64_t H, int64_t W, int64_t D,
                                    int64_t G, acc_t inv_cg) {
  __shared__ acc_t s_grad[kBackwardChunkD][kBackwardTileW];
  __shared__ acc_t s_source[kBackwardChunkC][kBackwardTileW + kBackwardChunkD];

  const int64_t h = blockIdx.x % H;  // blockIdx.x decodes to (b*G + g)*H + h
  const int64_t g = (blockIdx.x / H) % G;
  const int64_t b = blockIdx.x / (H * G);
  const int64_t w0 = int64_t(blockIdx.y) * kBackwardTileW;
  const int64_t c_block = int64_t(blockIdx.z) * kBackwardChunkC;  // first channel of the block, within group g
  const int64_t Cg = C / G, HW = H * W;
  const int nc = static_cast<int>(::min(static_cast<int64_t>(kBackwardChunkC), Cg - c_block));
  const int tx = threadIdx.x, ty = threadIdx.y;
  const int tid = ty * kBackwardTileW + tx, threads = kBackwardTileW * blockDim.y;
  const int64_t Dv = min(D, W);  // slices d >= W carry no gradient

  const scalar_t* grad_row = grad_volume + ((b * G + g) * D * H + h) * W;  // (b, g, 0, h, 0); d stride HW
  const scalar_t* source_row = source + ((b * C + g * Cg + c_block) * H + h) * W;

  acc_t acc[kBackwardChannelsPerThread];
#pragma unroll
  for (int i = 0; i < kBackwardChannelsPerThread; ++i) acc[i] = acc_t(0);

  for (int64_t d0 = 0; d0 < Dv; d0 += kBackwardChunkD) {
    for (int i = tid; i < kBackwardChunkD * kBackwardTileW; i += threads) {
      const int dd = i / kBackwardTileW, x = i % kBackwardTileW;
      const int64_t d = d0 + dd;
      // dR reads the diagonal gV[d][x + d]; dL reads gV[d][x], whose entries with x < d are constant zeros.
      const int64_t w = kGradRight ? w0 + x + d : w0 + x;
      const bool valid = d < Dv && w < W && (kGradRight || w >= d);
      s_grad[dd][x] = valid ? static_cast<acc_t>(grad_row[d * HW + w]) : acc_t(0);
    }
    // s_source[.][y] holds source pixel start + y.
    const int64_t start = kGradRight ? w0 + d0 : w0 - d0 - (kBackwardChunkD - 1);
    for (int i = tid; i < kBackwardChunkC * (kBackwardTileW + kBackwardChunkD); i += threads) {
      const int cc = i / (kBackwardTileW + kBackwardChunkD), y = i % (kBackwardTileW + kBackwardChunkD);
      const int64_t w = start + y;
      s_source[cc][y] = (cc < nc && w >= 0 && w < W) ? static_cast<acc_t>(source_row[cc * HW + w]) : acc_t(0);
    }
    __syncthreads();
#pragma unroll
    for (int dd = 0; dd < kBackwardChunkD; ++dd) {
      const acc_t gv = s_grad[dd][tx];
      const int y = kGradRight ? tx + dd : tx - dd + (kBackwardChunkD - 1);
#pragma unroll
      for (int i = 0; i < kBackwardChannelsPerThread; ++i)
        acc[i] += gv * s_source[ty * kBackwardChannelsPerThread + i][y];
    }
    __syncthreads();
  }

  const int64_t w = w0 + tx;
  if (w >= W) return;
#pragma unroll
  for (int i = 0; i < kBackwardChannelsPerThread; ++i) {
    const int cc = ty * kBackwardChannelsPerThread + i;
    if (cc < nc) grad_out[(b * C + g * Cg + c_block + cc) * HW + h * W + w] = static_cast<scalar_t>(acc[i] * inv_cg);
  }
}

int64_t ceil_div(int64_t a, int64_t b) { return (a + b - 1) / b; }

void check_cuda_grid(int64_t rows, int64_t tiles_y, int64_t tiles_z, const char* op) {
  TORCH_CHECK(rows <= std::numeric_limits<int32_t>::max() && tiles_y <= 65535 && tiles_z <= 65535, op,
              ": input too large for one launch (B*G*H = ", rows, ", width tiles = ", tiles_y, ", tiles = ", tiles_z,
              ")");
}

at::Tensor gwc_volume_forward_cuda(const at::Tensor& left, const at::Tensor& right, int64_t max_disp,
                                   int64_t num_groups) {
  check_gwc_volume_inputs(left, right, max_disp, num_groups);
  TORCH_CHECK(left.is_cuda(), "gwc_volume (CUDA kernel): inputs must be CUDA tensors, got ", left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3);
  auto volume = empty_output({B, num_groups, max_disp, H, W}, left.options());
  if (volume.numel() == 0) return volume;
  const auto l = left.contiguous(), r = right.contiguous();
  const int64_t rows = B * num_groups * H;
  const int64_t tiles_w = ceil_div(W, kForwardTileW), tiles_d = ceil_div(max_disp, kForwardTileD);
  check_cuda_grid(rows, tiles_w, tiles_d, "gwc_volume");
  const dim3 grid(static_cast<unsigned>(rows), static_cast<unsigned>(tiles_w), static_cast<unsigned>(tiles_d));
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_forward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    gwc_volume_forward_cuda_kernel<scalar_t, acc_t><<<grid, kForwardThreads, 0, stream>>>(
        l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(), volume.mutable_data_ptr<scalar_t>(), C, H, W,
        max_disp, num_groups, acc_t(1) / static_cast<acc_t>(C / num_groups), W % 4 == 0);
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
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3), Cg = C / num_groups;
  const int64_t rows = B * num_groups * H;
  const int64_t tiles_w = ceil_div(W, kBackwardTileW), tiles_c = ceil_div(Cg, kBackwardChunkC);
  check_cuda_grid(rows, tiles_w, tiles_c, "gwc_volume_backward");
  const dim3 grid(static_cast<unsigned>(rows), static_cast<unsigned>(tiles_w), static_cast<unsigned>(tiles_c));
  const dim3 block(kBackwardTileW,
                   static_cast<unsigned>(ceil_div(std::min<int64_t>(Cg, kBackwardChunkC), kBackwardChannelsPerThread)));
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_backward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(Cg);
    gwc_volume_backward_cuda_kernel<scalar_t, acc_t, false><<<grid, block, 0, stream>>>(
        g.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(), grad_left.mutable_data_ptr<scalar_t>(), C, H, W,
        max_disp, num_groups, inv_cg);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
    gwc_volume_backward_cuda_kernel<scalar_t, acc_t, true><<<grid, block, 0, stream>>>(
        g.const_data_ptr<scalar_t>(), l.const_data_ptr<scalar_t>(), grad_right.mutable_data_ptr<scalar_t>(), C, H, W,
        max_disp, num_groups, inv_cg);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return {grad_left, grad_right};
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("gwc_volume", &gwc_volume_forward_cuda);
  m.impl("gwc_volume_backward", &gwc_volume_backward_cuda);
}

}  // namespace igev_ext
