// Gradients of the features through an implicit group-wise correlation volume
// V[b,g,d,h,w] = mean_{c in g} L[b,c,h,w] R[b,c,h,w-d] (docs/ops.md §1), given its
// gradient gV by a functor, so the gwc and patch volumes share one gather:
//   dL[c][x] = 1/Cg sum_d gV[g][d][x]     * R[c][x - d]
//   dR[c][x] = 1/Cg sum_d gV[g][d][x + d] * L[c][x + d]
// The gradient tile is staged skewed for dR (row d shifted by d), so the
// diagonal becomes a column and both cases read shared memory alike. Each
// output element is summed by one thread in increasing d: deterministic, no atomics.
// A launch may cover image rows [h_begin, h_begin + rows) only: the volume's
// gradient can then come in chunks of rows.
// No ATen here (tests/test_cuda_volume_kernels_emulated.py runs the kernel on the CPU): the host launch
// is correlation_gather_launch.cuh.
#pragma once

#include <cstdint>

#include "launch_grid.cuh"
#include "staging.cuh"

namespace igev_ext {
namespace {

constexpr int kGatherLanesW = 16;                 // threads along x, 4 pixels each
constexpr int kGatherTileW = 4 * kGatherLanesW;   // 64 pixels per block
constexpr int kGatherChunkD = 16;                 // disparities staged per pass, used in quads
constexpr int kGatherChannelsPerThread = 4;
constexpr int kGatherChunkC = 16;                 // channels per block: blockDim.y <= 4 threads x 4 channels
constexpr int kGatherSourceW = kGatherTileW + kGatherChunkD;

// The gather's arguments besides the gradient: the other side's features (right for dL, left for dR) and
// the gradient written, both [B, C, H, W] contiguous, over image rows [h_begin, h_begin + rows).
template <typename scalar_t, typename acc_t>
struct CorrelationGatherParams {
  const scalar_t* __restrict__ source;
  scalar_t* __restrict__ grad_out;
  int64_t C, H, W, G, h_begin, rows;
  acc_t inv_cg;  // 1 / (C / G): the group mean
  // W % 4 == 0 and every row aligned: 4-wide access. A runtime flag, unlike the gwc forward's RowLayout: the
  // kernel is already instantiated per dtype, direction and gradient functor (six of them).
  bool vector;
};

// Gradient: `bins` (D of the implicit volume), `kRows` and `load4_rows(v, b, g, d, h, w, W)`, which sets
// v[r][k] = gV[b,g,d+r,h,w+k] as acc_t for r < kRows, w + k < W (w % 4 == 0; d a multiple of kRows)
// and leaves the rest.
// Each thread owns 4 consecutive pixels x 4 channels; per quad of disparities it reads the four
// gradient rows and, per channel, one aligned 8-wide window of the source (2 x 16-byte loads).
template <typename scalar_t, typename acc_t, bool kGradRight, typename Gradient>
__global__ void __launch_bounds__(kGatherLanesW* kGatherChunkC / kGatherChannelsPerThread)
    correlation_gather_cuda_kernel(const Gradient gradient, const CorrelationGatherParams<scalar_t, acc_t> params) {
  __shared__ __align__(32) acc_t s_grad[kGatherChunkD][kGatherTileW];
  // s_source[.][y] holds source pixel start + y of the current pass.
  __shared__ __align__(32) acc_t s_source[kGatherChunkC][kGatherSourceW];

  const int64_t C = params.C, H = params.H, W = params.W, G = params.G, rows = params.rows;
  const int64_t h = params.h_begin + blockIdx.x % rows;  // blockIdx.x decodes to (b*G + g)*rows + h - h_begin
  const int64_t g = (blockIdx.x / rows) % G;
  const int64_t b = blockIdx.x / (rows * G);
  const int64_t w0 = int64_t(blockIdx.y) * kGatherTileW;
  const int64_t c_block = int64_t(blockIdx.z) * kGatherChunkC;  // first channel of the block, within group g
  const int64_t Cg = C / G, HW = H * W;
  const int nc = static_cast<int>(::min(static_cast<int64_t>(kGatherChunkC), Cg - c_block));
  const int tx = threadIdx.x, ty = threadIdx.y;
  const int tid = ty * kGatherLanesW + tx, threads = kGatherLanesW * blockDim.y;
  const int64_t Dv = ::min(gradient.bins, W);  // slices d >= W carry no gradient
  const scalar_t* source_row = params.source + ((b * C + g * Cg + c_block) * H + h) * W;  // (b, g*Cg + c_block, h, 0)

  acc_t acc[kGatherChannelsPerThread][4];
#pragma unroll
  for (int i = 0; i < kGatherChannelsPerThread; ++i)
#pragma unroll
    for (int k = 0; k < 4; ++k) acc[i][k] = acc_t(0);

  for (int64_t d0 = 0; d0 < Dv; d0 += kGatherChunkD) {
    // Row dd holds gV[d][w0 + x] (dL; zero where x < d) or the diagonal gV[d][w0 + x + d] (dR), read
    // in aligned quads of 4 pixels. One load serves Gradient::kRows consecutive rows (a patch of a
    // patch volume: its rows share their output-gradient values), so the quads cover the union of
    // those rows' 64 pixels: kQuads from any start for dR, the 16 of the aligned tile for dL.
    constexpr int kRows = Gradient::kRows;
    static_assert(kGatherChunkD % kRows == 0, "a chunk of disparities holds whole patches");
    constexpr int kQuads = kGradRight ? (kGatherTileW + kRows + 5) / 4 : kGatherTileW / 4;
    for (int i = tid; i < (kGatherChunkD / kRows) * kQuads; i += threads) {
      const int p = i / kQuads, q = i % kQuads;
      const int64_t d_rows = d0 + p * kRows;  // rows d_rows + r, r < kRows
      const int64_t w = ((kGradRight ? w0 + d_rows : w0) & ~int64_t(3)) + 4 * q;
      acc_t v[kRows][4];
#pragma unroll
      for (int r = 0; r < kRows; ++r)
#pragma unroll
        for (int k = 0; k < 4; ++k) v[r][k] = acc_t(0);
      if (d_rows < Dv && w < W) gradient.load4_rows(v, b, g, d_rows, h, w, W);
#pragma unroll
      for (int r = 0; r < kRows; ++r) {
        const int dd = p * kRows + r;
        const int64_t d = d_rows + r;
        const int64_t row_start = kGradRight ? w0 + d : w0;  // pixel of s_grad[dd][0]
#pragma unroll
        for (int k = 0; k < 4; ++k) {
          const int64_t x = w + k - row_start;
          if (x >= 0 && x < kGatherTileW)
            s_grad[dd][x] = (d < Dv && (kGradRight || w + k >= d)) ? v[r][k] : acc_t(0);
        }
      }
    }
    const int64_t start = kGradRight ? w0 + d0 : w0 - d0 - kGatherChunkD;
    stage_rows(&s_source[0][0], kGatherSourceW, source_row, HW, nc, start, kGatherSourceW, W, params.vector, tid,
               threads);
    __syncthreads();
#pragma unroll
    for (int q = 0; q < kGatherChunkD / 4; ++q) {  // disparities d0 + 4q + dd, dd < 4
      acc_t gq[4][4];
#pragma unroll
      for (int dd = 0; dd < 4; ++dd) load4(gq[dd], &s_grad[4 * q + dd][4 * tx]);
      // dL: window[m] = S[x0 - (d0 + 4q) - 4 + m]; dR: window[m] = S[x0 + d0 + 4q + m].
      const int y = kGradRight ? 4 * tx + 4 * q : 4 * tx - 4 * q + kGatherChunkD - 4;
#pragma unroll
      for (int i = 0; i < kGatherChannelsPerThread; ++i) {
        const int cc = ty * kGatherChannelsPerThread + i;
        if (cc < nc) {  // only the last thread row of a small group has idle channels
          acc_t window[8];
          load4(window, &s_source[cc][y]);
          load4(window + 4, &s_source[cc][y + 4]);
#pragma unroll
          for (int dd = 0; dd < 4; ++dd)
#pragma unroll
            for (int k = 0; k < 4; ++k)
              acc[i][k] += gq[dd][k] * window[kGradRight ? k + dd : k - dd + 4];
        }
      }
    }
    __syncthreads();
  }

  const int64_t x0 = w0 + 4 * tx;
  if (x0 >= W) return;
#pragma unroll
  for (int i = 0; i < kGatherChannelsPerThread; ++i) {
    const int cc = ty * kGatherChannelsPerThread + i;
    if (cc < nc) {
      scalar_t* row = params.grad_out + (b * C + g * Cg + c_block + cc) * HW + h * W;  // (b, channel, h, :)
      Pack4<scalar_t> out;
#pragma unroll
      for (int k = 0; k < 4; ++k) out.v[k] = static_cast<scalar_t>(acc[i][k] * params.inv_cg);
      store4(row, x0, out, W, params.vector);
    }
  }
}

// A block per (b, g, image row, 64-pixel strip, chunk of 16 channels of the group), rows h_begin on.
inline TileGrid gather_grid(int64_t B, int64_t G, int64_t rows, int64_t W, int64_t Cg) {
  return {B * G * rows, ceil_div(W, kGatherTileW), ceil_div(Cg, kGatherChunkC)};
}

// Four thread rows even for small groups: the idle rows still share the staging.
inline dim3 gather_block() { return dim3(kGatherLanesW, kGatherChunkC / kGatherChannelsPerThread); }

}  // namespace
}  // namespace igev_ext
