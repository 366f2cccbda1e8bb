// Gradients of the features through an implicit group-wise correlation volume
// V[b,g,d,h,w] = mean_{c in g} L[b,c,h,w] R[b,c,h,w-d] (SPEC.md §1), given its
// gradient gV by a functor, so the gwc and patch volumes share one gather:
//   dL[c][x] = 1/Cg sum_d gV[g][d][x]     * R[c][x - d]
//   dR[c][x] = 1/Cg sum_d gV[g][d][x + d] * L[c][x + d]
// The gradient tile is staged skewed for dR (row d shifted by d), so the
// diagonal becomes a column and both cases read shared memory alike. Each
// output element is summed by one thread in increasing d: deterministic, no atomics.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/cuda/CUDAException.h>
#include <cuda_runtime.h>

#include <limits>

namespace igev_ext {
namespace {

constexpr int kGatherTileW = 128;  // one pixel per thread along x
constexpr int kGatherChunkD = 16;  // disparities staged per pass
constexpr int kGatherChunkC = 16;  // channels per block: blockDim.y threads x 4 channels
constexpr int kGatherChannelsPerThread = 4;

__host__ __device__ inline int64_t ceil_div(int64_t a, int64_t b) { return (a + b - 1) / b; }

inline void check_cuda_grid(int64_t x, int64_t y, int64_t z, const char* op) {
  TORCH_CHECK(x <= std::numeric_limits<int32_t>::max() && y <= 65535 && z <= 65535, op,
              ": input too large for one launch (grid ", x, " x ", y, " x ", z, ")");
}

// Gradient: `bins` (D of the implicit volume) and `operator()(b, g, d, h, w)` -> gV[b,g,d,h,w] as acc_t.
template <typename scalar_t, typename acc_t, bool kGradRight, typename Gradient>
__global__ void __launch_bounds__(kGatherTileW* kGatherChunkC / kGatherChannelsPerThread)
    correlation_gather_cuda_kernel(Gradient gradient, const scalar_t* __restrict__ source,
                                   scalar_t* __restrict__ grad_out, int64_t C, int64_t H, int64_t W, int64_t G,
                                   acc_t inv_cg) {
  __shared__ acc_t s_grad[kGatherChunkD][kGatherTileW];
  __shared__ acc_t s_source[kGatherChunkC][kGatherTileW + kGatherChunkD];

  const int64_t h = blockIdx.x % H;  // blockIdx.x decodes to (b*G + g)*H + h
  const int64_t g = (blockIdx.x / H) % G;
  const int64_t b = blockIdx.x / (H * G);
  const int64_t w0 = int64_t(blockIdx.y) * kGatherTileW;
  const int64_t c_block = int64_t(blockIdx.z) * kGatherChunkC;  // first channel of the block, within group g
  const int64_t Cg = C / G, HW = H * W;
  const int nc = static_cast<int>(::min(static_cast<int64_t>(kGatherChunkC), Cg - c_block));
  const int tx = threadIdx.x, ty = threadIdx.y;
  const int tid = ty * kGatherTileW + tx, threads = kGatherTileW * blockDim.y;
  const int64_t Dv = ::min(gradient.bins, W);  // slices d >= W carry no gradient
  const scalar_t* source_row = source + ((b * C + g * Cg + c_block) * H + h) * W;  // (b, g*Cg + c_block, h, 0)

  acc_t acc[kGatherChannelsPerThread];
#pragma unroll
  for (int i = 0; i < kGatherChannelsPerThread; ++i) acc[i] = acc_t(0);

  for (int64_t d0 = 0; d0 < Dv; d0 += kGatherChunkD) {
    for (int i = tid; i < kGatherChunkD * kGatherTileW; i += threads) {
      const int dd = i / kGatherTileW, x = i % kGatherTileW;
      const int64_t d = d0 + dd;
      // dR reads the diagonal gV[d][x + d]; dL reads gV[d][x], whose entries with x < d are constant zeros.
      const int64_t w = kGradRight ? w0 + x + d : w0 + x;
      const bool valid = d < Dv && w < W && (kGradRight || w >= d);
      s_grad[dd][x] = valid ? gradient(b, g, d, h, w) : acc_t(0);
    }
    // s_source[.][y] holds source pixel start + y.
    const int64_t start = kGradRight ? w0 + d0 : w0 - d0 - (kGatherChunkD - 1);
    for (int i = tid; i < kGatherChunkC * (kGatherTileW + kGatherChunkD); i += threads) {
      const int cc = i / (kGatherTileW + kGatherChunkD), y = i % (kGatherTileW + kGatherChunkD);
      const int64_t w = start + y;
      s_source[cc][y] = (cc < nc && w >= 0 && w < W) ? static_cast<acc_t>(source_row[cc * HW + w]) : acc_t(0);
    }
    __syncthreads();
#pragma unroll
    for (int dd = 0; dd < kGatherChunkD; ++dd) {
      const acc_t gv = s_grad[dd][tx];
      const int y = kGradRight ? tx + dd : tx - dd + (kGatherChunkD - 1);
#pragma unroll
      for (int i = 0; i < kGatherChannelsPerThread; ++i)
        acc[i] += gv * s_source[ty * kGatherChannelsPerThread + i][y];
    }
    __syncthreads();
  }

  const int64_t w = w0 + tx;
  if (w >= W) return;
#pragma unroll
  for (int i = 0; i < kGatherChannelsPerThread; ++i) {
    const int cc = ty * kGatherChannelsPerThread + i;
    if (cc < nc) grad_out[(b * C + g * Cg + c_block + cc) * HW + h * W + w] = static_cast<scalar_t>(acc[i] * inv_cg);
  }
}

// Writes grad_left and grad_right ([B, C, H, W], contiguous) from the implicit volume's gradient.
template <typename scalar_t, typename acc_t, typename Gradient>
void launch_correlation_gather(const Gradient& gradient, const at::Tensor& left, const at::Tensor& right,
                               at::Tensor& grad_left, at::Tensor& grad_right, int64_t num_groups,
                               cudaStream_t stream, const char* op) {
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3), Cg = C / num_groups;
  const int64_t rows = B * num_groups * H, tiles_w = ceil_div(W, kGatherTileW), tiles_c = ceil_div(Cg, kGatherChunkC);
  check_cuda_grid(rows, tiles_w, tiles_c, op);
  const dim3 grid(static_cast<unsigned>(rows), static_cast<unsigned>(tiles_w), static_cast<unsigned>(tiles_c));
  const dim3 block(kGatherTileW,
                   static_cast<unsigned>(ceil_div(std::min<int64_t>(Cg, kGatherChunkC), kGatherChannelsPerThread)));
  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(Cg);
  correlation_gather_cuda_kernel<scalar_t, acc_t, false, Gradient><<<grid, block, 0, stream>>>(
      gradient, right.const_data_ptr<scalar_t>(), grad_left.mutable_data_ptr<scalar_t>(), C, H, W, num_groups,
      inv_cg);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  correlation_gather_cuda_kernel<scalar_t, acc_t, true, Gradient><<<grid, block, 0, stream>>>(
      gradient, left.const_data_ptr<scalar_t>(), grad_right.mutable_data_ptr<scalar_t>(), C, H, W, num_groups,
      inv_cg);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

}  // namespace
}  // namespace igev_ext
