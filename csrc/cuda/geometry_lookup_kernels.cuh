// Device code of the geometry lookups (docs/ops.md §4), included by geo_volume_lookup_cuda.cu and
// corr_lookup_cuda.cu, and with no ATen in it so that tests/test_cuda_kernels_emulated.py can also run
// these kernels on the CPU (the volume gradient's line walk keeps a column of shared memory per thread and
// the correlation gradient's warps meet at __syncwarp: the emulation runs those two as cooperative threads).
//
// geo_volume_lookup: each volume [B, C, D, H, W] is read in place (any layout and
// float dtype, no permuted or fp32 copy, no stored pyramid); pixel (b, h, w) samples
// its own disparity line V[b, c, :, h, w] at disp * scale / 2^l + t.
// corr_lookup: the stored all-pairs correlation [B, H, W, W2], line corr[b, h, w, :]
// sampled at w / 2^l - disp / 2^l + t.
// Forward: a thread per (pixel, volume channel) or per correlation pixel, which walks its
// own line, with w fastest, so tap writes coalesce and neighbouring pixels read
// neighbouring addresses of nearby bins. Backward: a thread per volume line (the whole line
// where it fits, else a chunk of its bins) or a warp per correlation row gathers the taps that
// touched it (each pixel owns its line: deterministic, no atomics, zeros written too, no memset).
#pragma once

#include <cstdint>
#include <type_traits>

#include "dynamic_shared.cuh"
#include "grid_stride.cuh"
#include "linear_sampling.cuh"

namespace igev_ext {
namespace {

struct VolumeStrides {
  int64_t b, c, d, h, w;
};

struct VolumeShape {
  int64_t B, C, D, H, W;
};

// Level `level` of a line sampled at `position` (that of tap -r): tap k at out[k * HW] is
// (1 - a) P[first + k] + a P[first + k + 1], P the level's pooled bins, each read once for the two taps it weighs:
// T + 1 reads, not 2T. read(i) gives raw bin i; the level keeps `bins` pooled bins.
template <typename acc_t, typename Read>
__device__ __forceinline__ void sample_line_level(const Read& read, int64_t bins, int64_t level, acc_t position,
                                                  int64_t T, int64_t HW, acc_t* __restrict__ out) {
  const auto window = tap_window(position);
  if (!window.valid) {
    const acc_t value = invalid_tap_value(position);
    for (int64_t k = 0; k < T; ++k) out[k * HW] = value;
    return;
  }
  const auto walk = [&](auto pool_size) {  // pool_size: 2^level as a compile-time constant, or 0
    acc_t low = pooled_bin<acc_t, decltype(pool_size)::value>(read, bins, level, window.first);
#pragma unroll 9
    for (int64_t k = 0; k < T; ++k) {
      const acc_t high = pooled_bin<acc_t, decltype(pool_size)::value>(read, bins, level, window.first + k + 1);
      out[k * HW] = (acc_t(1) - window.a) * low + window.a * high;
      low = high;
    }
  };
  // levels 0 and 1 (all the networks use) with their pooling unrolled: the walk's reads then issue together rather
  // than one at a time, each waited on (benchmarks/NOTES.md, v7)
  if (level == 0) {
    walk(std::integral_constant<int, 1>{});
  } else if (level == 1) {
    walk(std::integral_constant<int, 2>{});
  } else {
    walk(std::integral_constant<int, 0>{});
  }
}

// out[b, (l*C + c)*T + k, h, w] = (1 - a) P_l[first + k] + a P_l[first + k + 1], P_l level l of V[b, c, :, h, w].
// A thread per (pixel, channel): blockIdx.y decodes to c, blockIdx.z to b. It walks its own line level by
// level (sample_line_level; H100 runs 2 and 3, build + 22 iterations at the train point: this walk 5.0 ms, a thread
// per output element 10.6 ms).
template <typename scalar_t, typename acc_t>
__global__ void geo_volume_lookup_forward_cuda_kernel(const scalar_t* __restrict__ volume, VolumeStrides s,
                                                      VolumeShape n, const acc_t* __restrict__ disp, acc_t scale,
                                                      int64_t levels, int64_t radius, acc_t* __restrict__ out) {
  const int64_t HW = n.H * n.W, T = taps(radius);
  const int64_t p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  const int64_t pixel_offset = (p / n.W) * s.h + (p % n.W) * s.w;
  IGEV_EXT_GRID_Z_LOOP(b, n.B) {
    const acc_t x = disp[b * HW + p] * scale;
    IGEV_EXT_GRID_Y_LOOP(c, n.C) {
      const scalar_t* line = volume + b * s.b + c * s.c + pixel_offset;
      const auto read = [&](int64_t d) { return static_cast<acc_t>(line[d * s.d]); };
      for (int64_t l = 0; l < levels; ++l)
        sample_line_level(read, n.D >> l, l, x / static_cast<acc_t>(int64_t(1) << l) - static_cast<acc_t>(radius), T,
                          HW, out + ((b * levels + l) * n.C + c) * T * HW + p);
    }
  }
}

constexpr int kBinChunk = 8;

__host__ __device__ inline int64_t bin_chunks(int64_t bins) { return (bins + kBinChunk - 1) / kBinChunk; }

// Up to kMaxLookupIterations lookups of one volume (a training step's GRU iterations): each one's output gradient
// and disparity, both contiguous ([B, levels*C*T, H, W] and [B, 1, H, W]), in the order their gradients are summed.
constexpr int kMaxLookupIterations = 32;

template <typename acc_t>
struct LookupIterations {
  const acc_t* grad[kMaxLookupIterations];
  const acc_t* disp[kMaxLookupIterations];
  int count;
};

// grad_volume[b, c, d, h, w] (contiguous) = sum_i sum_l (1 / 2^l) d(taps of level l at iteration i) / d(bin d >> l).
// A thread per pixel (blockIdx.z decodes to (b, c)) walks its line in chunks of kBinChunk bins: for a given chunk
// and bin every lane of a warp writes the same plane, so the stores coalesce whatever the pixels' windows (a thread
// per bin would scatter them over the planes its window covers). Per chunk, iteration and level, each pooled bin's
// gradient is formed once from taps read once (a level-l bin feeds 2^l raw bins); an iteration's levels are summed
// first, in order, then added to the chunk's running sum in the iterations' order, in registers: the additions
// autograd makes of per-iteration gradients, and each element written once for all iterations (the per-iteration
// read-modify-write of a buffer was most of a training step's lookup backward: benchmarks/NOTES.md).
// kAccumulate: the sum is added to the fp32 (fp64) buffer grad_volume where a window touched the element (elsewhere
// it is an exact zero and the element is neither read nor written). Index arithmetic is int past the window test,
// and 2^-l multiplies (benchmarks/NOTES.md: the same walk in int64 with divisions ran 1.7x slower).
template <typename out_t, typename acc_t, bool kAccumulate>
__global__ void geo_volume_lookup_backward_cuda_kernel(LookupIterations<acc_t> iterations, VolumeShape n, acc_t scale,
                                                       int64_t levels, int64_t radius,
                                                       out_t* __restrict__ grad_volume) {
  const int64_t HW = n.H * n.W;
  const int T = static_cast<int>(taps(radius)), chunks = static_cast<int>(bin_chunks(n.D));
  const int64_t p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  IGEV_EXT_GRID_Z_LOOP(bc, n.B * n.C) {
    const int64_t b = bc / n.C, c = bc % n.C;
    for (int chunk = 0; chunk < chunks; ++chunk) {
      const int d0 = chunk * kBinChunk;
      out_t* elements = grad_volume + (bc * n.D + d0) * HW + p;  // bin d0 + i at elements[i * HW]
      acc_t total[kBinChunk];
      bool hit[kBinChunk];
#pragma unroll
      for (int i = 0; i < kBinChunk; ++i) total[i] = acc_t(0), hit[i] = false;
      bool any = false;
      for (int it = 0; it < iterations.count; ++it) {
        const acc_t x = iterations.disp[it][b * HW + p] * scale;
        acc_t sum[kBinChunk];
        bool touched[kBinChunk];
#pragma unroll
        for (int i = 0; i < kBinChunk; ++i) sum[i] = acc_t(0), touched[i] = false;
        for (int l = 0; l < levels; ++l) {
          // the forward's window at x / 2^l, which x * 2^-l is exactly
          const acc_t inv_size = acc_t(1) / static_cast<acc_t>(int64_t(1) << l);
          const auto window = tap_window(x * inv_size - static_cast<acc_t>(radius));
          // the chunk's level-l bins low .. high against the window's first .. first + T; past this test the
          // tap index k = j - first lies within [-kBinChunk, T + kBinChunk]: int
          const int low = d0 >> l, high = (d0 + kBinChunk - 1) >> l, bins = static_cast<int>(n.D >> l);
          if (!window.valid || window.first > high || window.first + T < low) continue;
          const acc_t* g = iterations.grad[it] + ((b * levels + l) * n.C + c) * T * HW + p;  // tap t at g[t * HW]
          const auto tap = [&](int t) { return t >= 0 && t < T ? g[t * HW] : acc_t(0); };
          // pooled bin j is tap k = j - first's right neighbour and tap k - 1's left: it reads g(k) and g(k - 1)
          int j = low, k = static_cast<int>(low - window.first);
          acc_t g_right = tap(k), g_left = tap(k - 1);
          const auto bin = [&] {  // pooled bin j's gradient
            return bin_gradient(window.a, k, T, [&](int64_t t) { return t == k ? g_right : g_left; }) * inv_size;
          };
          acc_t gradient = bin();
#pragma unroll
          for (int i = 0; i < kBinChunk; ++i) {
            if (((d0 + i) >> l) != j) {  // the next pooled bin: slide the two taps by one
              ++j, ++k, g_left = g_right, g_right = tap(k);
              gradient = bin();
            }
            if (d0 + i >= n.D || j >= bins || k < 0 || k > T) continue;  // (bins: the sample pooling drops)
            sum[i] += gradient;
            touched[i] = true;
          }
        }
#pragma unroll
        for (int i = 0; i < kBinChunk; ++i) {
          if (!touched[i]) continue;
          // an element's first touch starts from the buffer's value (kAccumulate) or zero: the sums then run as
          // the buffer's in-place additions would, one iteration after another
          const acc_t start = hit[i] ? total[i] : kAccumulate ? static_cast<acc_t>(elements[i * HW]) : acc_t(0);
          total[i] = start + sum[i];
          hit[i] = any = true;
        }
      }
      if (kAccumulate && !any) continue;
#pragma unroll
      for (int i = 0; i < kBinChunk; ++i) {
        if (d0 + i >= n.D) break;
        if (kAccumulate && !hit[i]) continue;
        elements[i * HW] = static_cast<out_t>(total[i]);
      }
    }
  }
}

// Whether a window of pooled bins first .. first + taps, at `level` of a line with `bins` pooled bins there, covers
// any of them; if so [lo, hi] widens to the raw bins it covers (pooled bin j is raw bins j << level .. ((j + 1) <<
// level) - 1). The two line walks below visit only those raw bins.
template <typename I>
__host__ __device__ inline bool widen_to_window(int64_t first, int64_t taps, int64_t bins, int level, I& lo, I& hi) {
  if (first >= bins || first + taps < 0) return false;
  const I j_low = static_cast<I>(first > 0 ? first : 0);
  const I j_high = static_cast<I>(first + taps < bins ? first + taps : bins - 1);
  lo = j_low << level < lo ? j_low << level : lo;
  hi = ((j_high + 1) << level) - 1 > hi ? ((j_high + 1) << level) - 1 : hi;
  return true;
}

// The line walk of the same gradient (geo_volume_lookup_backward_cuda_kernel's sums, bit for bit), for lines that
// fit it (volume_line_walk_fits): a thread per pixel keeps its whole line's running sums in shared memory laid out
// [bin][thread], so that whatever bin each lane of a warp touches, the lanes hit distinct banks. It walks each lookup
// once: the raw bins its levels' windows cover, in order, with each level's pooled-bin gradient formed once from two
// sliding taps; per raw bin the levels' gradients are summed in order, then added to the bin's sum (the chunk walk
// ran its 6 chunks of a 48-bin line over every lookup, and most lanes of a warp idled on the chunks their windows
// missed; H100, build + 22 iterations at the train point, forward+backward 18.1 -> 13.7 ms: benchmarks/NOTES.md).
// The line is read (kAccumulate) and written a plane at a time, coalesced. A lookup's taps (levels * T of them) are
// first staged in the thread's column of shared memory below its line, their loads issued back to back: read where
// the walk needs them, each was a global load the walk waited on (H100, the same train point: the walk ran at a
// fifth of the memory's bandwidth, benchmarks/NOTES.md).
constexpr int kLineThreads = 128;
constexpr int kMaxLineBins = 64;   // a line's bins: the bits of the touched-bins mask
constexpr int kMaxLineLevels = 4;  // the levels' windows are registers
// The most dynamic shared memory the line walk asks for (it opts in above kDefaultDynamicSharedBytes, where the device
// allows it): the networks' lines (48 bins, two levels of 9 taps) take 33 KiB in fp32. Past 96 KiB an H100 SM
// (228 KiB) holds fewer than three blocks; the chunk walk takes such lines.
constexpr int64_t kMaxLineSharedBytes = 96 * 1024;

// A thread's column: its line's bins d at [d], then level l's tap t at [bins + l * T + t], each entry
// kLineThreads apart.
template <typename acc_t>
__host__ __device__ inline int64_t volume_line_shared_bytes(int64_t bins, int64_t levels, int64_t radius) {
  return (bins + levels * taps(radius)) * kLineThreads * static_cast<int64_t>(sizeof(acc_t));
}

template <typename acc_t>
__host__ __device__ inline bool volume_line_walk_fits(int64_t bins, int64_t levels, int64_t radius) {
  return bins <= kMaxLineBins && levels <= kMaxLineLevels &&
         volume_line_shared_bytes<acc_t>(bins, levels, radius) <= kMaxLineSharedBytes;
}

template <typename out_t, typename acc_t, bool kAccumulate>
__global__ void __launch_bounds__(kLineThreads)
    geo_volume_lookup_backward_line_cuda_kernel(LookupIterations<acc_t> iterations, VolumeShape n, acc_t scale,
                                                int64_t levels, int64_t radius, out_t* __restrict__ grad_volume) {
  const int64_t HW = n.H * n.W;
  const int T = static_cast<int>(taps(radius)), D = static_cast<int>(n.D);
  acc_t* line = reinterpret_cast<acc_t*>(dynamic_shared_memory()) + threadIdx.x;  // bin d at line[d * kLineThreads]
  acc_t* const staged = line + D * kLineThreads;
  const auto staged_tap = [&](int l, int t) -> acc_t& { return staged[(l * T + t) * kLineThreads]; };  // level l, tap t
  const int64_t p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  IGEV_EXT_GRID_Z_LOOP(bc, n.B * n.C) {
    const int64_t b = bc / n.C, c = bc % n.C;
    out_t* elements = grad_volume + bc * n.D * HW + p;  // bin d at elements[d * HW]
    for (int d = 0; d < D; ++d) line[d * kLineThreads] = kAccumulate ? static_cast<acc_t>(elements[d * HW]) : acc_t(0);
    uint64_t hit = 0;  // bit d: a window touched bin d
    for (int it = 0; it < iterations.count; ++it) {
      const acc_t x = iterations.disp[it][b * HW + p] * scale;
      // Every level's taps are staged before the disparity decides which windows are used (a level whose window
      // misses the line leaves its column unread): their loads then wait on memory together with the disparity's,
      // not after it (staged behind the window test, each lookup waited on memory twice in turn).
      for (int l = 0; l < levels; ++l) {
        const acc_t* g = iterations.grad[it] + ((b * levels + l) * n.C + c) * T * HW + p;  // tap t at g[t * HW]
#pragma unroll 9
        for (int t = 0; t < T; ++t) staged_tap(l, t) = g[t * HW];
      }
      // level l's window: taps staged_tap(l, .), the fractional weight a[l], pooled bins first[l] .. first[l] + T;
      // the walk's state, pooled bin j[l] = tap k[l]'s right neighbour, its gradient from the taps g_left, g_right
      acc_t a[kMaxLineLevels], g_left[kMaxLineLevels], g_right[kMaxLineLevels], gradient[kMaxLineLevels];
      int first[kMaxLineLevels], j[kMaxLineLevels], k[kMaxLineLevels];
      bool on[kMaxLineLevels];
      int lo = D, hi = -1;  // the raw bins the windows cover
#pragma unroll
      for (int l = 0; l < kMaxLineLevels; ++l) {
        on[l] = false;
        if (l >= levels) continue;
        const auto window = tap_window(x * (acc_t(1) / static_cast<acc_t>(1 << l)) - static_cast<acc_t>(radius));
        if (!window.valid || !widen_to_window(window.first, T, D >> l, l, lo, hi)) continue;
        // past this test first lies within [-T, bins): int
        on[l] = true, first[l] = static_cast<int>(window.first), a[l] = window.a;
      }
      const auto tap = [&](int l, int t) { return t >= 0 && t < T ? staged_tap(l, t) : acc_t(0); };
      const auto bin = [&](int l) {  // pooled bin j[l]'s gradient
        return bin_gradient(a[l], k[l], T, [&](int64_t t) { return t == k[l] ? g_right[l] : g_left[l]; }) *
               (acc_t(1) / static_cast<acc_t>(1 << l));
      };
#pragma unroll
      for (int l = 0; l < kMaxLineLevels; ++l) {
        if (!on[l]) continue;
        j[l] = lo >> l, k[l] = j[l] - first[l], g_right[l] = tap(l, k[l]), g_left[l] = tap(l, k[l] - 1);
        gradient[l] = bin(l);
      }
      for (int d = lo; d <= hi; ++d) {
        acc_t sum = acc_t(0);
        bool touched = false;
#pragma unroll
        for (int l = 0; l < kMaxLineLevels; ++l) {
          if (!on[l]) continue;
          if ((d >> l) != j[l]) {  // the next pooled bin: slide the two taps by one
            ++j[l], ++k[l], g_left[l] = g_right[l], g_right[l] = tap(l, k[l]);
            gradient[l] = bin(l);
          }
          if (j[l] >= (D >> l) || k[l] < 0 || k[l] > T) continue;  // (bins: the sample pooling drops)
          sum += gradient[l];
          touched = true;
        }
        if (!touched) continue;
        line[d * kLineThreads] += sum;
        hit |= uint64_t(1) << d;
      }
    }
    for (int d = 0; d < D; ++d)
      if (!kAccumulate || ((hit >> d) & 1)) elements[d * HW] = static_cast<out_t>(line[d * kLineThreads]);
  }
}

// grad_disp[b, 0, h, w] += sum_{l, c, t} g * (P_l[first + t + 1] - P_l[first + t]) * scale / 2^l.
template <typename scalar_t, typename acc_t>
__global__ void geo_volume_lookup_disp_backward_cuda_kernel(const acc_t* __restrict__ grad,
                                                            const scalar_t* __restrict__ volume, VolumeStrides s,
                                                            VolumeShape n, const acc_t* __restrict__ disp, acc_t scale,
                                                            int64_t levels, int64_t radius,
                                                            acc_t* __restrict__ grad_disp) {
  const int64_t HW = n.H * n.W, T = taps(radius);
  IGEV_EXT_GRID_STRIDE_LOOP(index, n.B * HW) {  // index decodes to (b, h, w)
    const int64_t p = index % HW, b = index / HW;
    acc_t sum = acc_t(0);
    for (int64_t l = 0; l < levels; ++l) {
      const acc_t slope_scale = scale / static_cast<acc_t>(int64_t(1) << l);
      const auto window = tap_window(disp[index] * slope_scale - static_cast<acc_t>(radius));
      if (!window.valid) continue;
      const int64_t bins = n.D >> l;
      for (int64_t c = 0; c < n.C; ++c) {
        const scalar_t* line = volume + b * s.b + c * s.c + (p / n.W) * s.h + (p % n.W) * s.w;
        const auto read = [&](int64_t d) { return static_cast<acc_t>(line[d * s.d]); };
        const acc_t* g = grad + (b * levels * n.C + l * n.C + c) * T * HW + p;
        acc_t low = pooled_bin<acc_t>(read, bins, l, window.first);
        for (int64_t k = 0; k < T; ++k) {
          const acc_t high = pooled_bin<acc_t>(read, bins, l, window.first + k + 1);
          sum += g[k * HW] * (high - low) * slope_scale;
          low = high;
        }
      }
    }
    grad_disp[index] += sum;
  }
}

struct CorrShape {
  int64_t B, H, W, W2;
};

struct CorrStrides {
  int64_t b, h, w, v;
};

// out[b, l*T + k, h, w] = (1 - a) P_l[first + k] + a P_l[first + k + 1], P_l level l of corr[b, h, w, :],
// first + a the position (w - disp) / 2^l - r of tap -r. A thread per pixel (blockIdx.z decodes to b) walks its
// row level by level, as the volumes' forward (sample_line_level): a thread per output element read its two bins
// from a row of its own, so every load of a warp touched 32 rows, and each row's sectors reached the SM once per
// output channel (H100, build + 22 iterations at the train point: 33 us a lookup, a fifth of the bandwidth;
// benchmarks/NOTES.md, v7).
template <typename scalar_t, typename acc_t>
__global__ void corr_lookup_forward_cuda_kernel(const scalar_t* __restrict__ corr, CorrStrides s, CorrShape n,
                                                const acc_t* __restrict__ disp, int64_t levels, int64_t radius,
                                                acc_t* __restrict__ out) {
  const int64_t HW = n.H * n.W, T = taps(radius);
  const int64_t p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  const int64_t w = p % n.W, pixel_offset = (p / n.W) * s.h + w * s.w;
  IGEV_EXT_GRID_Z_LOOP(b, n.B) {
    const acc_t position = static_cast<acc_t>(w) - disp[b * HW + p];
    const scalar_t* line = corr + b * s.b + pixel_offset;
    const auto read = [&](int64_t v) { return static_cast<acc_t>(line[v * s.v]); };
    for (int64_t l = 0; l < levels; ++l)
      sample_line_level(read, n.W2 >> l, l, position / static_cast<acc_t>(int64_t(1) << l) - static_cast<acc_t>(radius),
                        T, HW, out + (b * levels + l) * T * HW + p);
  }
}

constexpr int kCorrGradThreads = 128;  // 4 warps: a pixel each
constexpr int kCorrStagedTaps = 64;    // taps of a lookup a warp stages in shared memory (the networks': 2 * 9)

// grad_corr[b, h, w, v] (contiguous) = sum over the lookups (LookupIterations, each grad [B, levels*T, H, W]): a warp
// per pixel (b, h, w) holds its row of the gradient and walks each lookup once, its lanes along the bins that the
// lookup's windows cover (a bin per lane and lookup, so a lookup's sums need no atomics; the __syncwarp between
// lookups orders one lane's addition before the next lookup's, by whichever lane, to the same bin). A lookup's levels
// are summed first, then added to the row in the lookups' order (as the volumes' gradient). kAccumulate: added to the
// fp32 (fp64) buffer grad_corr where a window touched the bin; otherwise the row starts at zero and takes one lookup
// (the plain backward), so its out_t holds one sum. The block per pixel before it had every thread of the row find
// every lookup's windows, most of them for bins no window touched. A pixel's taps sit HW apart, so a lane reading
// its own two taps fetched a sector per tap: the warp first stages the lookup's first kCorrStagedTaps taps in shared
// memory, a load per lane, and reads them from there (each tap's sector fetched once, not once per lane and level).
template <typename out_t, typename acc_t, bool kAccumulate>
__global__ void __launch_bounds__(kCorrGradThreads)
    corr_lookup_backward_cuda_kernel(LookupIterations<acc_t> iterations, CorrShape n, int64_t levels, int64_t radius,
                                     out_t* __restrict__ grad_corr) {
  __shared__ acc_t staged_taps[kCorrGradThreads / 32][kCorrStagedTaps];
  const int64_t HW = n.H * n.W, T = taps(radius);
  const int lane = static_cast<int>(threadIdx.x % 32);
  acc_t* staged = staged_taps[threadIdx.x / 32];  // channel i = l * T + t of the lookup at staged[i]
  const int64_t pixel = int64_t(blockIdx.x) * (kCorrGradThreads / 32) + threadIdx.x / 32;  // decodes to (b, h, w)
  if (pixel >= n.B * HW) return;  // a whole warp: the warp's barriers below see all its lanes
  const int64_t b = pixel / HW, p = pixel % HW;
  out_t* row = grad_corr + pixel * n.W2;  // bin v at row[v]
  if (!kAccumulate) {
    for (int64_t v = lane; v < n.W2; v += 32) row[v] = out_t(0);
    __syncwarp();
  }
  for (int it = 0; it < iterations.count; ++it) {
    const acc_t position = static_cast<acc_t>(p % n.W) - iterations.disp[it][pixel];
    const acc_t* g_it = iterations.grad[it] + b * levels * T * HW + p;  // channel i at g_it[i * HW]
    for (int64_t i = lane; i < levels * T && i < kCorrStagedTaps; i += 32) staged[i] = g_it[i * HW];
    __syncwarp();
    const auto channel = [&](int64_t i) { return i < kCorrStagedTaps ? staged[i] : g_it[i * HW]; };
    int64_t lo = n.W2, hi = -1;  // the bins the windows cover
    for (int64_t l = 0; l < levels; ++l) {
      const auto window = tap_window(position / static_cast<acc_t>(int64_t(1) << l) - static_cast<acc_t>(radius));
      if (window.valid) widen_to_window(window.first, T, n.W2 >> l, static_cast<int>(l), lo, hi);
    }
    for (int64_t v = lo + lane; v <= hi; v += 32) {
      acc_t sum = acc_t(0);
      bool touched = false;
      for (int64_t l = 0; l < levels; ++l) {
        const int64_t j = v >> l;
        if (j >= (n.W2 >> l)) continue;
        const acc_t size = static_cast<acc_t>(int64_t(1) << l);
        const auto window = tap_window(position / size - static_cast<acc_t>(radius));
        const int64_t k = j - window.first;
        if (!window.valid || k < 0 || k > T) continue;
        sum += bin_gradient(window.a, k, T, [&](int64_t t) { return channel(l * T + t); }) / size;
        touched = true;
      }
      if (touched) row[v] = static_cast<out_t>(static_cast<acc_t>(row[v]) + sum);
    }
    __syncwarp();
  }
}

// grad_disp[b, 0, h, w] = -sum_{l, t} g * (P_l[first + t + 1] - P_l[first + t]) / 2^l.
template <typename scalar_t, typename acc_t>
__global__ void corr_lookup_disp_backward_cuda_kernel(const acc_t* __restrict__ grad,
                                                      const scalar_t* __restrict__ corr, CorrStrides s, CorrShape n,
                                                      const acc_t* __restrict__ disp, int64_t levels, int64_t radius,
                                                      acc_t* __restrict__ grad_disp) {
  const int64_t HW = n.H * n.W, T = taps(radius);
  IGEV_EXT_GRID_STRIDE_LOOP(index, n.B * HW) {
    const int64_t p = index % HW, b = index / HW, w = p % n.W;
    const scalar_t* line = corr + b * s.b + (p / n.W) * s.h + w * s.w;
    const auto read = [&](int64_t v) { return static_cast<acc_t>(line[v * s.v]); };
    acc_t sum = acc_t(0);
    for (int64_t l = 0; l < levels; ++l) {
      const acc_t size = static_cast<acc_t>(int64_t(1) << l);
      const auto window = tap_window((static_cast<acc_t>(w) - disp[index]) / size - static_cast<acc_t>(radius));
      if (!window.valid) continue;
      const int64_t bins = n.W2 >> l;
      const acc_t* g = grad + (b * levels + l) * T * HW + p;
      acc_t low = pooled_bin<acc_t>(read, bins, l, window.first);
      for (int64_t k = 0; k < T; ++k) {
        const acc_t high = pooled_bin<acc_t>(read, bins, l, window.first + k + 1);
        sum -= g[k * HW] * (high - low) / size;
        low = high;
      }
    }
    grad_disp[index] = sum;
  }
}

// Launch geometry (threads per block: kElementThreads, the correlation gradient's kCorrGradThreads; the
// disparity gradients run element_blocks over the B * H * W pixels).
inline dim3 volume_forward_grid(const VolumeShape& n) { return pixel_grid(n.H * n.W, n.C, n.B); }
inline dim3 volume_backward_grid(const VolumeShape& n) { return pixel_grid(n.H * n.W, 1, n.B * n.C); }
inline dim3 volume_line_backward_grid(const VolumeShape& n) {
  return dim3(static_cast<unsigned int>((n.H * n.W + kLineThreads - 1) / kLineThreads), 1,
              static_cast<unsigned int>(std::min(n.B * n.C, kMaxGridYZ)));
}
inline dim3 corr_forward_grid(const CorrShape& n) { return pixel_grid(n.H * n.W, 1, n.B); }
inline dim3 corr_backward_grid(const CorrShape& n) {
  return dim3(static_cast<unsigned int>((n.B * n.H * n.W + kCorrGradThreads / 32 - 1) / (kCorrGradThreads / 32)));
}

}  // namespace
}  // namespace igev_ext
