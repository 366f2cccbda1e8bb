// Device code of the adaptive patch-matching volumes (docs/ops.md §2), included by patch_volume_cuda.cu,
// and with no ATen in it so that tests/test_cuda_volume_kernels_emulated.py can also run it on the CPU.
#pragma once

#include <algorithm>
#include <cstdint>
#include <type_traits>

#include "correlation_tile.cuh"
#include "launch_grid.cuh"
#include "staging.cuh"

namespace igev_ext {
namespace {

constexpr int kOutputChunk = 8;  // output channels per thread (IGEV++ has 8)
constexpr int kForwardThreads = 128;
constexpr int kWeightGradThreads = 256;

// Patch sizes of the tiled path: k divides a thread's 8 disparities of a correlation tile.
template <typename F>
bool dispatch_tiled_patch_size(int64_t k, F&& f) {
  switch (k) {
    case 1: f(std::integral_constant<int, 1>{}); return true;
    case 2: f(std::integral_constant<int, 2>{}); return true;
    case 4: f(std::integral_constant<int, 4>{}); return true;
    case 8: f(std::integral_constant<int, 8>{}); return true;
    default: return false;
  }
}

// The patch forward kernels' arguments (tiled and direct): features [B, C, H, W] contiguous, the weight
// [O, G, k] in acc_t, the output [B, O, J, H, W].
template <typename scalar_t, typename acc_t>
struct PatchVolumeForwardParams {
  const scalar_t* __restrict__ left;
  const scalar_t* __restrict__ right;
  const acc_t* __restrict__ weight;
  scalar_t* __restrict__ out;
  int64_t C, H, W, G, O, J, k;  // the tiled kernels take k as their template K
  acc_t inv_cg;                 // 1 / (C / G): the group mean
  bool vector;                  // tiled: W % 4 == 0 and every row aligned, 4-wide access (direct: unused)
};

// The weight-gradient kernels' arguments: the output gradient [B, O, J, H, W] and features, contiguous, and
// the per-block partials [blocks, O, G, k] in acc_t.
template <typename scalar_t, typename acc_t>
struct PatchWeightGradParams {
  const scalar_t* __restrict__ grad;
  const scalar_t* __restrict__ left;
  const scalar_t* __restrict__ right;
  acc_t* __restrict__ partials;
  int64_t C, H, W, G, O, J, k;  // as PatchVolumeForwardParams
  acc_t inv_cg;
  bool vector;
};

// Output channels per block of the tiled forward: 16 accumulator quads per thread whatever k.
template <int K>
constexpr int tiled_output_chunk() { return 16 / (8 / K) < 8 ? 16 / (8 / K) : 8; }

// fn(jb, j, o) for each of a thread's patches j = d_first / K + jb < J (kBins = 8 / K of its tile's 8
// disparities) and each of the block's output channels o0 + o < O, o < kChunk.
template <int K, int kChunk, typename F>
__device__ __forceinline__ void for_each_patch_output(int64_t d_first, int64_t J, int64_t o0, int64_t O, F&& fn) {
#pragma unroll
  for (int jb = 0; jb < 8 / K; ++jb) {
    const int64_t j = d_first / K + jb;
    if (j >= J) break;
#pragma unroll
    for (int o = 0; o < kChunk; ++o) {
      if (o0 + o >= O) break;
      fn(jb, j, o);
    }
  }
}

// The tile's elements that are volume entries: w >= d (the volume is zero below, by definition) and
// w < W. The folds skip the others outright, as the CPU kernels do, so NaN/inf in the features, the
// weights or the output gradient reaches no sum it is not part of.
__device__ __forceinline__ void tile_mask(bool (&valid)[8][4], int64_t w_first, int64_t d_first, int64_t W) {
#pragma unroll
  for (int j = 0; j < 8; ++j)
#pragma unroll
    for (int k = 0; k < 4; ++k) valid[j][k] = w_first + k >= d_first + j && w_first + k < W;
}

template <typename scalar_t, typename acc_t, int K>
__global__ void __launch_bounds__(kTileThreads)
    patch_volume_forward_tiled_cuda_kernel(const PatchVolumeForwardParams<scalar_t, acc_t> params) {
  const int64_t C = params.C, H = params.H, W = params.W, G = params.G, O = params.O, J = params.J;
  constexpr int kBins = 8 / K;  // patches in a thread's 8 disparities
  constexpr int kChunk = tiled_output_chunk<K>();
  __shared__ CorrelationTileStorage<acc_t> s;
  const int64_t chunks = ceil_div(O, kChunk);
  const int64_t o0 = (blockIdx.x % chunks) * kChunk;  // blockIdx.x decodes to (b*H + h)*chunks + chunk
  const int64_t h = (blockIdx.x / chunks) % H;
  const int64_t b = blockIdx.x / (chunks * H);
  const int64_t w0 = int64_t(blockIdx.y) * kTileW;
  const TileThread t(threadIdx.x);
  const int64_t Cg = C / G, HW = H * W, D = J * K;
  const int64_t w_first = w0 + 4 * t.wq;

  for (int64_t d0 = 0; d0 < D; d0 += kTileD) {  // block-uniform
    const int64_t d_first = d0 + 8 * t.dq;      // this thread's patches: j = d_first / K + jb, jb < kBins
    bool valid[8][4];
    tile_mask(valid, w_first, d_first, W);
    acc_t sum[kChunk][kBins][4];
#pragma unroll
    for (int o = 0; o < kChunk; ++o)
#pragma unroll
      for (int jb = 0; jb < kBins; ++jb)
#pragma unroll
        for (int k = 0; k < 4; ++k) sum[o][jb][k] = acc_t(0);
    for (int64_t g = 0; g < G; ++g) {
      const int64_t row = ((b * C + g * Cg) * H + h) * W;  // (b, g*Cg, h, 0)
      acc_t v[8][4];  // the left rows change with g: staged for each tile
      correlation_tile(v, s, params.left + row, params.right + row, Cg, HW, W, w0, d0, params.vector, false);
#pragma unroll
      for (int o = 0; o < kChunk; ++o) {
        if (o0 + o >= O) break;
#pragma unroll
        for (int tap = 0; tap < K; ++tap) {
          const acc_t wt = params.weight[((o0 + o) * G + g) * K + tap];
#pragma unroll
          for (int jb = 0; jb < kBins; ++jb)
#pragma unroll
            for (int k = 0; k < 4; ++k)
              sum[o][jb][k] += valid[jb * K + tap][k] ? wt * v[jb * K + tap][k] : acc_t(0);
        }
      }
    }
    if (w_first >= W) continue;
    for_each_patch_output<K, kChunk>(d_first, J, o0, O, [&](int jb, int64_t j, int o) {
      scalar_t* line = params.out + (((b * O + o0 + o) * J + j) * H + h) * W;  // line (b, o, j, h, :)
      Pack4<scalar_t> p;
#pragma unroll
      for (int k = 0; k < 4; ++k) p.v[k] = static_cast<scalar_t>(sum[o][jb][k] * params.inv_cg);
      store4(line, w_first, p, W, params.vector);
    });
  }
}

// Blocks an SM the tiled weight gradient asks ptxas for: 4 for the networks' patches (k = 2, 4) in fp32
// accumulation, which with the groups in the grid otherwise took 151 registers at k = 4 (3 blocks an SM; 128
// before); none for k = 8 and fp64, which would spill.
template <typename acc_t, int K>
constexpr int weight_grad_tiled_min_blocks() { return sizeof(acc_t) == 4 && K <= 4 ? 4 : 1; }

// dW partials of one block (b, h, group c, 64-pixel strip):
//   partials[block][o][c][t] = sum_{j, w in strip} gOut[b,o,j,h,w] * V[b,c,kj+t,h,w],
// block = (b*H + h, strip). Each thread folds its tiles with the output gradient, then the block sums the
// threads' values in a fixed order (warp shuffle tree, then the warps in index order). A block per group: the
// G blocks of a strip run side by side and read its output gradient from L2 together (a block looping over
// the groups read it G times from memory, H100: the two weight gradients were 1.8 of the op's 4.9 ms,
// benchmarks/NOTES.md).
template <typename scalar_t, typename acc_t, int K>
__global__ void __launch_bounds__(kTileThreads, weight_grad_tiled_min_blocks<acc_t, K>())
    patch_volume_weight_grad_tiled_cuda_kernel(const PatchWeightGradParams<scalar_t, acc_t> params) {
  const int64_t C = params.C, H = params.H, W = params.W, G = params.G, O = params.O, J = params.J;
  constexpr int kChunk = 8, kWarps = kTileThreads / 32;
  __shared__ CorrelationTileStorage<acc_t> s;
  __shared__ acc_t s_warp[kWarps][kChunk * K];
  const int64_t g = blockIdx.x % G, bh = blockIdx.x / G;  // blockIdx.x decodes to (b*H + h)*G + g
  const int64_t h = bh % H, b = bh / H;
  const int64_t w0 = int64_t(blockIdx.y) * kTileW;
  const int64_t block = bh * gridDim.y + blockIdx.y;  // the partials' (b*H + h, strip)
  const TileThread t(threadIdx.x);
  const int lane = threadIdx.x % 32, warp = threadIdx.x / 32;
  const int64_t Cg = C / G, HW = H * W, D = J * K;
  const int64_t w_first = w0 + 4 * t.wq;

  for (int64_t o0 = 0; o0 < O; o0 += kChunk) {
    const int64_t row = ((b * C + g * Cg) * H + h) * W;  // (b, g*Cg, h, 0)
    bool left_staged = false;
    acc_t p[kChunk][K];
#pragma unroll
    for (int o = 0; o < kChunk; ++o)
#pragma unroll
      for (int tap = 0; tap < K; ++tap) p[o][tap] = acc_t(0);
    for (int64_t d0 = 0; d0 < D; d0 += kTileD) {  // block-uniform
      acc_t v[8][4];
      left_staged = correlation_tile(v, s, params.left + row, params.right + row, Cg, HW, W, w0, d0, params.vector,
                                     left_staged);
      const int64_t d_first = d0 + 8 * t.dq;
      if (w_first >= W) continue;
      bool valid[8][4];
      tile_mask(valid, w_first, d_first, W);
      for_each_patch_output<K, kChunk>(d_first, J, o0, O, [&](int jb, int64_t j, int o) {
        acc_t gq[4] = {acc_t(0), acc_t(0), acc_t(0), acc_t(0)};
        load4_converted(gq, params.grad + (((b * O + o0 + o) * J + j) * H + h) * W + w_first, W - w_first,
                        params.vector);
#pragma unroll
        for (int tap = 0; tap < K; ++tap)
#pragma unroll
          for (int k = 0; k < 4; ++k)
            p[o][tap] += valid[jb * K + tap][k] ? gq[k] * v[jb * K + tap][k] : acc_t(0);
      });
    }
#pragma unroll
    for (int o = 0; o < kChunk; ++o)
#pragma unroll
      for (int tap = 0; tap < K; ++tap) {
        acc_t value = p[o][tap];
#pragma unroll
        for (int offset = 16; offset > 0; offset /= 2) value += __shfl_down_sync(0xffffffffu, value, offset);
        if (lane == 0) s_warp[warp][o * K + tap] = value;
      }
    __syncthreads();
    if (threadIdx.x < kChunk * K) {
      const int o = threadIdx.x / K, tap = threadIdx.x % K;
      acc_t total = acc_t(0);
      for (int i = 0; i < kWarps; ++i) total += s_warp[i][threadIdx.x];
      if (o0 + o < O) params.partials[((block * O + o0 + o) * G + g) * K + tap] = total * params.inv_cg;
    }
    __syncthreads();
  }
}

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
    patch_volume_forward_cuda_kernel(const PatchVolumeForwardParams<scalar_t, acc_t> params) {
  const int64_t C = params.C, H = params.H, W = params.W, G = params.G, O = params.O, J = params.J, k = params.k;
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
      const acc_t v = correlation(params.left, params.right, b, c, d, h, w, C, Cg, H, W, params.inv_cg);
#pragma unroll
      for (int o = 0; o < kOutputChunk; ++o)
        if (o0 + o < O) acc[o] += params.weight[((o0 + o) * G + c) * k + t] * v;
    }
  }
#pragma unroll
  for (int o = 0; o < kOutputChunk; ++o)
    if (o0 + o < O) params.out[(((b * O + o0 + o) * J + j) * H + h) * W + w] = static_cast<scalar_t>(acc[o]);
}

// dW partials of one image row (b, h): partials[row][o][c][t] = sum_{j,w} gOut[b,o,j,h,w] * V[b,c,kj+t,h,w].
template <typename scalar_t, typename acc_t>
__global__ void __launch_bounds__(kWeightGradThreads)
    patch_volume_weight_grad_cuda_kernel(const PatchWeightGradParams<scalar_t, acc_t> params) {
  const int64_t C = params.C, H = params.H, W = params.W, G = params.G, O = params.O, J = params.J, k = params.k;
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
            const acc_t v = correlation(params.left, params.right, b, c, d, h, w, C, Cg, H, W, params.inv_cg);
#pragma unroll
            for (int o = 0; o < kOutputChunk; ++o)
              if (o0 + o < O)
                p[o] += static_cast<acc_t>(params.grad[(((b * O + o0 + o) * J + j) * H + h) * W + w]) * v;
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
            params.partials[((row * O + o0 + o) * G + c) * k + t] = s_sum[o][0];
        __syncthreads();
      }
    }
  }
}

// gV[b,c,d,h,w] of the implicit volume: sum_o W[o,c,d%k] * gOut[b,o,d/k,h,w]. With kRows = k (the
// tiled patch sizes) one load of gOut serves the k rows of a patch; kRows = 1 serves any k.
template <typename scalar_t, typename acc_t, int kRowsPerLoad>
struct PatchVolumeGradient {
  const scalar_t* grad;
  const acc_t* weight;
  int64_t O, G, J, k, H, bins;
  bool vector;  // W % 4 == 0 and grad aligned: 4-wide loads
  static constexpr int kRows = kRowsPerLoad;
  __device__ void load4_rows(acc_t (&v)[kRows][4], int64_t b, int64_t c, int64_t d, int64_t h, int64_t w,
                             int64_t W) const {
    const int64_t j = d / k, t = d % k;  // t = 0 when kRows = k
    for (int64_t o = 0; o < O; ++o) {
      acc_t g[4] = {acc_t(0), acc_t(0), acc_t(0), acc_t(0)};
      load4_converted(g, grad + (((b * O + o) * J + j) * H + h) * W + w, W - w, vector);
      const acc_t* wt = weight + (o * G + c) * k + t;
#pragma unroll
      for (int r = 0; r < kRows; ++r)
#pragma unroll
        for (int i = 0; i < 4; ++i) v[r][i] += wt[r] * g[i];
    }
  }
};

constexpr int kMaxRanges = 4;  // outputs of one multi_range_volumes call on CUDA (IGEV++ has 3)

// One output of multi_range_volumes seen from its backward: its gradient [B, O, J, H, W] (null: none
// reached it) over V's first k*J bins, through weight [O, G, k] (acc_t), or the plain slice (weight null, k = 1).
template <typename scalar_t, typename acc_t>
struct RangeGradient {
  const scalar_t* grad;
  const acc_t* weight;
  int64_t O, k;
};

template <typename scalar_t, typename acc_t>
struct MultiRangeGradients {
  RangeGradient<scalar_t, acc_t> ranges[kMaxRanges];
  int count;
  int64_t G, J;
};

constexpr int kChunkFraction = 8;   // a chunk of V's gradient holds 1/8 of V's image rows (at least one)
constexpr int kChunkGroups = 8;     // groups per thread of the chunk kernel
constexpr int kChunkThreads = 64;   // threads along w, 4 pixels each (IGEV++ rows are 180-200 px at 1/4)

// V's gradient over image rows [h_begin, h_begin + rows), every group and bin, formed once from every
// output's gradient (the gathers would otherwise form it per group and feature: each output gradient
// read 2G times, the cost that dominated the backward on the H100):
//   chunk[b, g, d, h - h_begin, w] = gOut0[b, g, d, h, w] (d < J) + sum_o W[o,g,d%k] gOut[b, o, d/k, h, w] (d < kJ)
// A thread owns 4 pixels x up to kChunkGroups groups of one bin.
template <typename scalar_t, typename acc_t>
__global__ void __launch_bounds__(kChunkThreads)
    multi_range_volume_gradient_cuda_kernel(MultiRangeGradients<scalar_t, acc_t> spec, acc_t* __restrict__ chunk,
                                            int64_t h_begin, int64_t rows, int64_t chunk_rows, int64_t bins,
                                            int64_t H, int64_t W, bool vector) {
  const int64_t G = spec.G, J = spec.J, group_chunks = ceil_div(G, kChunkGroups);
  // blockIdx.x decodes to (b*rows + h - h_begin)*group_chunks + group chunk; blockIdx.z is the bin.
  const int64_t g0 = (blockIdx.x % group_chunks) * kChunkGroups;
  const int64_t hh = (blockIdx.x / group_chunks) % rows, h = h_begin + hh;
  const int64_t b = blockIdx.x / (group_chunks * rows);
  const int64_t w = (int64_t(blockIdx.y) * kChunkThreads + threadIdx.x) * 4;
  const int64_t d = blockIdx.z;
  if (w >= W) return;
  acc_t acc[kChunkGroups][4];
#pragma unroll
  for (int gg = 0; gg < kChunkGroups; ++gg)
#pragma unroll
    for (int k = 0; k < 4; ++k) acc[gg][k] = acc_t(0);
  for (int i = 0; i < spec.count; ++i) {
    const RangeGradient<scalar_t, acc_t>& range = spec.ranges[i];
    if (range.grad == nullptr || d >= range.k * J) continue;
    if (range.weight == nullptr) {  // the slice: channel g of its gradient is V's group g
#pragma unroll
      for (int gg = 0; gg < kChunkGroups; ++gg) {
        if (g0 + gg >= G) break;
        acc_t v[4] = {acc_t(0), acc_t(0), acc_t(0), acc_t(0)};
        load4_converted(v, range.grad + (((b * G + g0 + gg) * J + d) * H + h) * W + w, W - w, vector);
#pragma unroll
        for (int k = 0; k < 4; ++k) acc[gg][k] += v[k];
      }
      continue;
    }
    const int64_t j = d / range.k, t = d % range.k;
    for (int64_t o = 0; o < range.O; ++o) {
      acc_t v[4] = {acc_t(0), acc_t(0), acc_t(0), acc_t(0)};
      load4_converted(v, range.grad + (((b * range.O + o) * J + j) * H + h) * W + w, W - w, vector);
      const acc_t* wt = range.weight + (o * G + g0) * range.k + t;  // W[o, g0 + gg, t] = wt[gg * k]
#pragma unroll
      for (int gg = 0; gg < kChunkGroups; ++gg) {
        if (g0 + gg >= G) break;
#pragma unroll
        for (int k = 0; k < 4; ++k) acc[gg][k] += wt[gg * range.k] * v[k];
      }
    }
  }
#pragma unroll
  for (int gg = 0; gg < kChunkGroups; ++gg) {
    if (g0 + gg >= G) break;
    Pack4<acc_t> p;
#pragma unroll
    for (int k = 0; k < 4; ++k) p.v[k] = acc[gg][k];
    store4(chunk + (((b * G + g0 + gg) * bins + d) * chunk_rows + hh) * W, w, p, W, vector);
  }
}

// gV of the gathers, read from a chunk [B, G, bins, chunk_rows, W] of rows from h_begin on.
template <typename acc_t>
struct VolumeGradientRows {
  const acc_t* chunk;
  int64_t G, bins, h_begin, chunk_rows;
  bool vector;  // W % 4 == 0: 4-wide loads
  static constexpr int kRows = 1;
  __device__ void load4_rows(acc_t (&v)[1][4], int64_t b, int64_t g, int64_t d, int64_t h, int64_t w,
                             int64_t W) const {
    load4_converted(v[0], chunk + (((b * G + g) * bins + d) * chunk_rows + h - h_begin) * W + w, W - w, vector);
  }
};

// Grids. Tiled forward: blockIdx.x decodes to (b*H + h)*chunks + output chunk, blockIdx.y to the strip.
template <int K>
TileGrid patch_forward_tiled_grid(int64_t B, int64_t H, int64_t O, int64_t W) {
  return {B * H * ceil_div(O, tiled_output_chunk<K>()), ceil_div(W, kTileW)};
}

// Direct forward: as the tiled one with kForwardThreads pixels per block, blockIdx.z the patch j.
inline TileGrid patch_forward_direct_grid(int64_t B, int64_t H, int64_t O, int64_t W, int64_t J) {
  return {B * H * ceil_div(O, kOutputChunk), ceil_div(W, kForwardThreads), J};
}

// Weight-gradient grids and their partials' blocks: the tiled kernel a block per (b*H + h, group) and strip, its
// partials one per (b*H + h, strip); the direct kernel a block per image row.
struct WeightGradGrid {
  TileGrid grid;
  int64_t partial_blocks;
};
inline WeightGradGrid patch_weight_grad_tiled_grid(int64_t B, int64_t H, int64_t W, int64_t G) {
  const int64_t strips = ceil_div(W, kTileW);
  return {{B * H * G, strips}, B * H * strips};
}
inline WeightGradGrid patch_weight_grad_direct_grid(int64_t B, int64_t H) { return {{B * H}, B * H}; }

// Image rows per chunk of V's gradient: 1/kChunkFraction of them, at least one. The chunk is in the accumulation
// dtype, so it takes the same bytes for fp32 and bf16 features. The rows are not halved for bf16: the gathers'
// grid scales with them, and at the train point 4 rows filled about a third of the H100 (benchmarks/NOTES.md).
inline int64_t multi_range_chunk_rows(int64_t H) { return std::clamp<int64_t>(H / kChunkFraction, 1, H); }

// The chunk kernel over `rows` image rows: blockIdx.x decodes to (b*rows + row)*group_chunks + group chunk,
// blockIdx.y to 4*kChunkThreads pixels, blockIdx.z to the bin.
inline TileGrid multi_range_gradient_grid(int64_t B, int64_t rows, int64_t G, int64_t W, int64_t bins) {
  return {B * rows * ceil_div(G, kChunkGroups), ceil_div(W, 4 * kChunkThreads), bins};
}

}  // namespace
}  // namespace igev_ext
