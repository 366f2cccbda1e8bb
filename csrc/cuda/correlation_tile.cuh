// A 64-disparity x 64-pixel tile of the group-wise correlation volume, computed by one
// 128-thread block in registers (docs/ops.md §1): the gwc forward writes it out, the patch
// volume kernels fold it with the patch weights or the output gradient, so all three share
// one inner loop.
//
// Thread (wq, dq) = (tid % 16, tid / 16) owns pixels w_first + k (k < 4, w_first = w0 + 4 wq)
// and disparities d_first + j (j < 8, d_first = d0 + 8 dq). The right-feature values it needs
// form one 11-wide diagonal window, read with three aligned 4-wide shared-memory loads per
// channel: reuse along the diagonal w - d is what keeps shared-memory traffic below the
// output write stream.
#pragma once

#include <cstdint>

#include "staging.cuh"

namespace igev_ext {
namespace {

constexpr int kTileLanesW = 16;                                // lanes of a warp along w, 4 pixels each
constexpr int kTileW = 4 * kTileLanesW;                        // 64 pixels per block
constexpr int kTileThreads = 128;                              // 4 warps x 2 half-warps = 8 disparity octets
constexpr int kTileD = 8 * (kTileThreads / kTileLanesW);       // 64 disparities per tile
constexpr int kTileChunkC = 16;                                // channels staged per pass

template <typename acc_t>
struct CorrelationTileStorage {
  __align__(32) acc_t left[kTileChunkC][kTileW];
  // right[c][x] holds right-feature pixel w0 - d0 - kTileD + x of the current tile.
  __align__(32) acc_t right[kTileChunkC][kTileW + kTileD];
};

struct TileThread {
  int wq, dq;
  __device__ explicit TileThread(int tid) : wq(tid % kTileLanesW), dq(tid / kTileLanesW) {}
};

// acc[j][k] = sum_{c < Cg} L[c][w_first + k] * R[c][w_first + k - d_first - j], unscaled; right pixels
// outside [0, W) read as zero (so w < d gives 0 for finite features; callers mask it for NaN/inf).
// left_row / right_row point at (b, g*Cg, h, 0); channel c is c * HW further. `left_staged` says the
// left strip of these rows is already in `s` (when Cg fits one chunk it is staged once per block
// and row); returns whether it is now. Every thread of the block must call it (it synchronises).
template <typename scalar_t, typename acc_t>
__device__ __forceinline__ bool correlation_tile(acc_t (&acc)[8][4], CorrelationTileStorage<acc_t>& s,
                                                 const scalar_t* __restrict__ left_row,
                                                 const scalar_t* __restrict__ right_row, int64_t Cg, int64_t HW,
                                                 int64_t W, int64_t w0, int64_t d0, bool vector, bool left_staged) {
  const int tid = threadIdx.x;
  const TileThread t(tid);
  // Window base: s.right[c][rb + i] is right pixel w_first - d_first - 8 + i.
  const int rb = 4 * t.wq - 8 * t.dq + kTileD - 8;
#pragma unroll
  for (int j = 0; j < 8; ++j)
#pragma unroll
    for (int k = 0; k < 4; ++k) acc[j][k] = acc_t(0);
  if (w0 + kTileW - 1 < d0) return left_staged;  // every pixel has w < d: block-uniform, all zeros
  for (int64_t c0 = 0; c0 < Cg; c0 += kTileChunkC) {
    const int nc = static_cast<int>(::min(static_cast<int64_t>(kTileChunkC), Cg - c0));
    if (!left_staged || Cg > kTileChunkC) {
      stage_rows(&s.left[0][0], kTileW, left_row + c0 * HW, HW, nc, w0, kTileW, W, vector, tid, kTileThreads);
      left_staged = true;
    }
    stage_rows(&s.right[0][0], kTileW + kTileD, right_row + c0 * HW, HW, nc, w0 - d0 - kTileD, kTileW + kTileD, W,
               vector, tid, kTileThreads);
    __syncthreads();
    for (int cc = 0; cc < nc; ++cc) {
      acc_t l[4], r[12];
      load4(l, &s.left[cc][4 * t.wq]);
      load4(r, &s.right[cc][rb]);
      load4(r + 4, &s.right[cc][rb + 4]);
      load4(r + 8, &s.right[cc][rb + 8]);
#pragma unroll
      for (int j = 0; j < 8; ++j)
#pragma unroll
        for (int k = 0; k < 4; ++k) acc[j][k] += l[k] * r[k - j + 8];  // right pixel w - d
    }
    __syncthreads();
  }
  return left_staged;
}

}  // namespace
}  // namespace igev_ext
