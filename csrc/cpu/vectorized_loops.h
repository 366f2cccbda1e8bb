// The inner loops of the CPU kernels over contiguous rows: a[i] += x[i] * y[i],
// a[i] += s * x[i], sum_i x[i] * y[i], and the row-wise loops of the geometry
// lookups (linear_sampling.h). Each is built once per instruction set (AVX-512,
// AVX2, baseline) and chosen at load time, so the library stays portable while
// the hot loops are vectorised; the lookups' window gather is built for AVX-512
// and AVX2, their tap stores likewise, each taken where the CPU has it.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>

#if defined(__x86_64__) && defined(__GNUC__)
#define IGEV_EXT_AVX512_KERNELS 1  // the AVX-512 kernels below: GCC/Clang vector extensions and intrinsics
#include <immintrin.h>
#else
#define IGEV_EXT_AVX512_KERNELS 0
#endif

namespace igev_ext::cpu {

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define IGEV_EXT_TARGET_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define IGEV_EXT_TARGET_CLONES
#endif

IGEV_EXT_TARGET_CLONES inline void multiply_accumulate(float* __restrict a, const float* __restrict x,
                                                        const float* __restrict y, int64_t n) {
  for (int64_t i = 0; i < n; ++i) a[i] += x[i] * y[i];
}

IGEV_EXT_TARGET_CLONES inline void multiply_accumulate(double* __restrict a, const double* __restrict x,
                                                        const double* __restrict y, int64_t n) {
  for (int64_t i = 0; i < n; ++i) a[i] += x[i] * y[i];
}

IGEV_EXT_TARGET_CLONES inline void scale_accumulate(float* __restrict a, float s, const float* __restrict x,
                                                     int64_t n) {
  for (int64_t i = 0; i < n; ++i) a[i] += s * x[i];
}

IGEV_EXT_TARGET_CLONES inline void scale_accumulate(double* __restrict a, double s, const double* __restrict x,
                                                     int64_t n) {
  for (int64_t i = 0; i < n; ++i) a[i] += s * x[i];
}

// Eight interleaved partial sums combined in a fixed order: vectorisable without
// reassociation, so the result is the same on every run and thread count.
template <typename T>
IGEV_EXT_TARGET_CLONES inline T dot_lanes(const T* __restrict x, const T* __restrict y, int64_t n) {
  constexpr int kLanes = 8;
  T lanes[kLanes] = {};
  int64_t i = 0;
  for (; i + kLanes <= n; i += kLanes)
    for (int l = 0; l < kLanes; ++l) lanes[l] += x[i + l] * y[i + l];
  for (int l = 0; i < n; ++i, ++l) lanes[l] += x[i] * y[i];
  T sum = 0;
  for (int l = 0; l < kLanes; ++l) sum += lanes[l];
  return sum;
}

inline float dot(const float* x, const float* y, int64_t n) { return dot_lanes(x, y, n); }
inline double dot(const double* x, const double* y, int64_t n) { return dot_lanes(x, y, n); }

// The lanes of the vector window gather: 64 bytes of T (one AVX-512 register) and the integer type of
// the same width, for per-lane comparisons.
template <typename T>
struct Lanes {
  static constexpr int64_t count = 64 / sizeof(T);
  using Index = std::conditional_t<sizeof(T) == 4, int32_t, int64_t>;
};

#if IGEV_EXT_AVX512_KERNELS

// The kernels below are built for one instruction set each and called where the CPU has it: the window
// gather keeps up to kWindowChunk slot vectors in registers (a 64-byte group in AVX-512's 32 registers, as
// two 32-byte halves in AVX2's 16); the tap stores stream each cache line whole (one 64-byte store on
// AVX-512, two 32-byte ones on AVX2).
inline bool cpu_has_avx512() {
  static const bool available = __builtin_cpu_supports("avx512f");
  return available;
}

inline bool cpu_has_avx2() {
  static const bool available = __builtin_cpu_supports("avx2");
  return available;
}

inline bool cpu_has_fma() {
  static const bool available = __builtin_cpu_supports("fma");
  return available;
}

// Slots of a window the vector gather holds in registers at once: 10 is r = 4's whole window (2r + 2, the
// radius of every model of the family), and 10 vectors plus the mask and the loaded row still fit AVX2's 16
// registers. A larger window is gathered kWindowChunk slots at a time, the rest (window sizes are even: 2r + 2)
// two at a time: the same loads as one pass, only the starts' comparisons repeat.
constexpr int64_t kWindowChunk = 10;

// One vector of a group of the window gather below, slots [slot0, slot0 + kSlots) of its windows: acc[k]
// lane i = bin low + rel[i] + slot0 + k. For each start j in [first, last] (the vector's lanes' window
// starts), one comparison finds its lanes and each slot k merges the vector of bin row j + slot0 + k into
// them (one masked load per start and slot). kChecked: some of those rows lie outside [0, bins); they are
// skipped (their slots read 0). Vec / Mask: the vector width of the caller's instruction set.
template <bool kChecked, int64_t kSlots, typename Vec, typename Mask, typename T, typename Size>
__attribute__((always_inline)) inline void gather_window_vector(T* __restrict window, int64_t n,
                                                                const T* __restrict group_lines, int64_t bin_stride,
                                                                Size size, int64_t bins, int64_t slot0, int64_t low,
                                                                int64_t first, int64_t last,
                                                                const typename Lanes<T>::Index* __restrict rel) {
  using Index = typename Lanes<T>::Index;
  const T mean = T(1) / static_cast<T>(size);  // exact: a power of two
  const int64_t row_stride = size * bin_stride;  // between pooled bins
  Mask start;
  std::memcpy(&start, rel, sizeof start);
  Vec acc[kSlots];
  for (int64_t k = 0; k < kSlots; ++k) acc[k] = Vec{};
  for (int64_t j = first; j <= last; ++j) {
    const Mask hit = start == static_cast<Index>(j - low);  // the lanes whose window starts at bin j
    const T* base = group_lines + (j + slot0) * row_stride;
    for (int64_t k = 0; k < kSlots; ++k) {
      if (kChecked && (j + slot0 + k < 0 || j + slot0 + k >= bins)) continue;
      Vec v, u;
      std::memcpy(&v, base + k * row_stride, sizeof v);
      for (int64_t m = 1; m < size; ++m) {
        std::memcpy(&u, base + k * row_stride + m * bin_stride, sizeof u);
        v += u;
      }
      acc[k] = (Vec)(((Mask)v & hit) | ((Mask)acc[k] & ~hit));
    }
  }
  for (int64_t k = 0; k < kSlots; ++k) {
    const Vec out = acc[k] * mean;
    std::memcpy(window + (slot0 + k) * n, &out, sizeof out);
  }
}

// Slots [slot0, slot0 + kSlots) of one vector's windows, unchecked where every row they read is in the level.
template <int64_t kSlots, typename Vec, typename Mask, typename T, typename Size>
__attribute__((always_inline)) inline void gather_window_slots(T* __restrict window, int64_t n,
                                                               const T* __restrict group_lines, int64_t bin_stride,
                                                               Size size, int64_t bins, int64_t slot0, int64_t low,
                                                               int64_t first, int64_t last,
                                                               const typename Lanes<T>::Index* __restrict rel) {
  if (first + slot0 >= 0 && last + slot0 + kSlots <= bins)
    gather_window_vector<false, kSlots, Vec, Mask>(window, n, group_lines, bin_stride, size, bins, slot0, low, first,
                                                   last, rel);
  else
    gather_window_vector<true, kSlots, Vec, Mask>(window, n, group_lines, bin_stride, size, bins, slot0, low, first,
                                                  last, rel);
}

// The window gather of linear_sampling.h for `groups` groups of Lanes<T>::count pixels whose lines are
// contiguous in w (pixel w at lines + w), `slots` bins per window (any even count): group g is pixels
// origin[g] + i, lane i with slot 0 at bin low[g] + rel[g * count + i] (rel far negative: an empty window);
// groups whose windows start more than max_spread bins apart are left to the caller. The window vectors
// of a group stay in registers, kWindowChunk slots at a time, while every bin row they need is merged in
// as a whole vector (pooled over `size` rows): (spread + 1) * slots masked loads per group instead of one
// scalar load per pixel and slot. window[k * n + w] as gather_windows. A group is one 64-byte vector
// (AVX-512) or two 32-byte ones done one after the other (AVX2: the 10 slot registers of a 64-byte group
// would not fit its 16). GCC/Clang vector extensions; loads and stores through memcpy (unaligned, no
// aliasing questions).
template <int64_t kVectorBytes, typename T, typename Size>
__attribute__((always_inline)) inline void gather_window_groups(T* __restrict window, int64_t n,
                                                                const T* __restrict lines, int64_t bin_stride,
                                                                Size size, int64_t bins, int64_t slots,
                                                                const int64_t* __restrict origin,
                                                                const int64_t* __restrict low,
                                                                const int64_t* __restrict high,
                                                                const typename Lanes<T>::Index* __restrict rel,
                                                                int64_t groups, int64_t max_spread) {
  using Index = typename Lanes<T>::Index;
  typedef T Vec __attribute__((vector_size(kVectorBytes)));
  typedef Index Mask __attribute__((vector_size(kVectorBytes)));
  constexpr int64_t kVectorLanes = kVectorBytes / sizeof(T);
  constexpr int64_t kAhead = 2;  // groups
  for (int64_t g = 0; g < groups; ++g) {
    // The bin rows of the group kAhead on are requested now: H*W elements apart from bin to bin, where no
    // hardware prefetcher follows.
    if (const int64_t ahead = g + kAhead; ahead < groups && high[ahead] - low[ahead] <= max_spread)
      for (int64_t j = std::max<int64_t>(low[ahead], 0); j < std::min(high[ahead] + slots, bins); ++j)
        for (int64_t m = 0; m < size; ++m) __builtin_prefetch(lines + origin[ahead] + (j * size + m) * bin_stride);
    if (high[g] - low[g] > max_spread) continue;
    for (int64_t lane = 0; lane < Lanes<T>::count; lane += kVectorLanes) {
      T* vector_window = window + origin[g] + lane;
      const T* vector_lines = lines + origin[g] + lane;
      const Index* vector_rel = rel + g * Lanes<T>::count + lane;
      // The starts of this vector's windows (a half group on AVX2 spans about half the group's starts).
      int64_t first = std::numeric_limits<int64_t>::max(), last = std::numeric_limits<int64_t>::min();
      for (int64_t i = 0; i < kVectorLanes; ++i)
        if (vector_rel[i] >= 0)  // a window that is not empty
          first = std::min(first, low[g] + vector_rel[i]), last = std::max(last, low[g] + vector_rel[i]);
      if (first > last) {  // every window empty: every slot 0
        for (int64_t k = 0; k < slots; ++k) std::fill_n(vector_window + k * n, kVectorLanes, T(0));
        continue;
      }
      int64_t slot0 = 0;
      for (; slot0 + kWindowChunk <= slots; slot0 += kWindowChunk)
        gather_window_slots<kWindowChunk, Vec, Mask>(vector_window, n, vector_lines, bin_stride, size, bins, slot0,
                                                     low[g], first, last, vector_rel);
      for (; slot0 < slots; slot0 += 2)
        gather_window_slots<2, Vec, Mask>(vector_window, n, vector_lines, bin_stride, size, bins, slot0, low[g],
                                          first, last, vector_rel);
    }
  }
}

template <typename T, typename Size>
__attribute__((target("avx512f"))) void gather_window_lanes(T* __restrict window, int64_t n, const T* __restrict lines,
                                                            int64_t bin_stride, Size size, int64_t bins, int64_t slots,
                                                            const int64_t* __restrict origin,
                                                            const int64_t* __restrict low,
                                                            const int64_t* __restrict high,
                                                            const typename Lanes<T>::Index* __restrict rel,
                                                            int64_t groups, int64_t max_spread) {
  gather_window_groups<64>(window, n, lines, bin_stride, size, bins, slots, origin, low, high, rel, groups,
                           max_spread);
}

template <typename T, typename Size>
__attribute__((target("avx2"))) void gather_window_lanes_avx2(T* __restrict window, int64_t n,
                                                              const T* __restrict lines, int64_t bin_stride, Size size,
                                                              int64_t bins, int64_t slots,
                                                              const int64_t* __restrict origin,
                                                              const int64_t* __restrict low,
                                                              const int64_t* __restrict high,
                                                              const typename Lanes<T>::Index* __restrict rel,
                                                              int64_t groups, int64_t max_spread) {
  gather_window_groups<32>(window, n, lines, bin_stride, size, bins, slots, origin, low, high, rel, groups,
                           max_spread);
}

// The streaming store of one vector of taps, fma(a, hi, low_term), for each instruction set: its own target
// function (inlined once the shared loop below is inlined into a function of the same target; intrinsics
// cannot be called from the untargeted loop).
struct StreamAvx512 {
  static constexpr int64_t kBytes = 64;  // one store per cache line
  template <typename T, typename Vec>
  __attribute__((target("avx512f"))) static inline void fma_stream(T* out, Vec a, Vec hi, Vec low_term) {
    if constexpr (std::is_same_v<T, float>)
      _mm512_stream_ps(out, _mm512_fmadd_ps((__m512)a, (__m512)hi, (__m512)low_term));
    else
      _mm512_stream_pd(out, _mm512_fmadd_pd((__m512d)a, (__m512d)hi, (__m512d)low_term));
  }
};

struct StreamAvx2 {
  static constexpr int64_t kBytes = 32;  // two stores per cache line
  template <typename T, typename Vec>
  __attribute__((target("avx2,fma"))) static inline void fma_stream(T* out, Vec a, Vec hi, Vec low_term) {
    if constexpr (std::is_same_v<T, float>)
      _mm256_stream_ps(out, _mm256_fmadd_ps((__m256)a, (__m256)hi, (__m256)low_term));
    else
      _mm256_stream_pd(out, _mm256_fmadd_pd((__m256d)a, (__m256d)hi, (__m256d)low_term));
  }
};

// interpolate_taps and stream_rows (row_buffers.h) in one pass: tap = fma(a, window[t + 1], (1 - a) *
// window[t]), each whole 64-byte line of an output row computed in vectors and streamed (Stream: one
// store per line on AVX-512, two on AVX2), the row's partial lines at either end computed alike in
// scalars (std::fma: the same roundings, whatever the row's alignment) and stored plainly.
template <typename Stream, typename T>
__attribute__((always_inline)) inline void stream_tap_rows(T* __restrict y, int64_t y_stride,
                                                           const T* __restrict window, const T* __restrict a,
                                                           int64_t taps, int64_t n) {
  typedef T Vec __attribute__((vector_size(Stream::kBytes)));
  constexpr int64_t kLine = 64 / sizeof(T), kVectorLanes = Stream::kBytes / sizeof(T);
  for (int64_t t = 0; t < taps; ++t) {
    T* out = y + t * y_stride;
    const T *lo = window + t * n, *hi = lo + n;
    int64_t w = 0;
    for (; w < n && reinterpret_cast<std::uintptr_t>(out + w) % 64 != 0; ++w)
      out[w] = std::fma(a[w], hi[w], (T(1) - a[w]) * lo[w]);
    for (; w + kLine <= n; w += kLine)
      for (int64_t v = w; v < w + kLine; v += kVectorLanes) {
        Vec va, vlo, vhi;
        std::memcpy(&va, a + v, sizeof va);
        std::memcpy(&vlo, lo + v, sizeof vlo);
        std::memcpy(&vhi, hi + v, sizeof vhi);
        Stream::template fma_stream<T>(out + v, va, vhi, (T(1) - va) * vlo);
      }
    for (; w < n; ++w) out[w] = std::fma(a[w], hi[w], (T(1) - a[w]) * lo[w]);
  }
}

template <typename T>
__attribute__((target("avx512f"))) void stream_taps(T* __restrict y, int64_t y_stride, const T* __restrict window,
                                                    const T* __restrict a, int64_t taps, int64_t n) {
  stream_tap_rows<StreamAvx512>(y, y_stride, window, a, taps, n);
}

template <typename T>
__attribute__((target("avx2,fma"))) void stream_taps_avx2(T* __restrict y, int64_t y_stride,
                                                          const T* __restrict window, const T* __restrict a,
                                                          int64_t taps, int64_t n) {
  stream_tap_rows<StreamAvx2>(y, y_stride, window, a, taps, n);
}

#endif

// The taps of a row of lookups from their windows [taps + 1][n]: y[t * y_stride + w] =
// (1 - a[w]) * window[t * n + w] + a[w] * window[(t + 1) * n + w], one contiguous output row per tap.
template <typename T>
IGEV_EXT_TARGET_CLONES inline void interpolate_taps(T* __restrict y, int64_t y_stride, const T* __restrict window,
                                                    const T* __restrict a, int64_t taps, int64_t n) {
  for (int64_t t = 0; t < taps; ++t)
    for (int64_t w = 0; w < n; ++w)
      y[t * y_stride + w] = (T(1) - a[w]) * window[t * n + w] + a[w] * window[(t + 1) * n + w];
}

// Its adjoint: the windows' gradient [taps + 1][n] from the taps' gradient rows g[t * g_stride + w]:
// window[k * n + w] = a[w] * g[k - 1] + (1 - a[w]) * g[k], the terms of taps -1 and `taps` absent.
template <typename T>
IGEV_EXT_TARGET_CLONES inline void tap_window_gradient(T* __restrict window, const T* __restrict g, int64_t g_stride,
                                                       const T* __restrict a, int64_t taps, int64_t n) {
  for (int64_t w = 0; w < n; ++w) window[w] = (T(1) - a[w]) * g[w];
  for (int64_t k = 1; k < taps; ++k)
    for (int64_t w = 0; w < n; ++w)
      window[k * n + w] = a[w] * g[(k - 1) * g_stride + w] + (T(1) - a[w]) * g[k * g_stride + w];
  for (int64_t w = 0; w < n; ++w) window[taps * n + w] = a[w] * g[(taps - 1) * g_stride + w];
}

// The disparity gradient of a row of lookups: sum[w] += g[t * g_stride + w] * (window[(t + 1) * n + w] -
// window[t * n + w]) * s for t = 0..taps-1 in order, s the position's derivative (the slope of each tap's segment).
template <typename T>
IGEV_EXT_TARGET_CLONES inline void accumulate_slopes(T* __restrict sum, T s, const T* __restrict g, int64_t g_stride,
                                                     const T* __restrict window, int64_t taps, int64_t n) {
  for (int64_t t = 0; t < taps; ++t)
    for (int64_t w = 0; w < n; ++w) sum[w] += g[t * g_stride + w] * (window[(t + 1) * n + w] - window[t * n + w]) * s;
}

// out[k] = sum_c x[c * x_stride] * rows[c * row_stride + k] for the kWindowLanes lanes k: one pixel's
// feature against kWindowLanes consecutive bins of rows laid out [c][bin] (the caller pads them so
// every lane is readable). Vectorised over k (a broadcast and one FMA per channel), with four
// interleaved partial sums over c (independent FMA chains) combined in a fixed order: the result is
// the same on every run and thread count.
constexpr int64_t kWindowLanes = 16;

template <typename T>
IGEV_EXT_TARGET_CLONES inline void window_dot(T* __restrict out, const T* __restrict x, int64_t x_stride,
                                              const T* __restrict rows, int64_t row_stride, int64_t n) {
  T s0[kWindowLanes] = {}, s1[kWindowLanes] = {}, s2[kWindowLanes] = {}, s3[kWindowLanes] = {};
  int64_t c = 0;
  for (; c + 4 <= n; c += 4) {
    const T x0 = x[c * x_stride], x1 = x[(c + 1) * x_stride], x2 = x[(c + 2) * x_stride], x3 = x[(c + 3) * x_stride];
    const T *r0 = rows + c * row_stride, *r1 = r0 + row_stride, *r2 = r1 + row_stride, *r3 = r2 + row_stride;
    for (int64_t k = 0; k < kWindowLanes; ++k) {
      s0[k] += x0 * r0[k];
      s1[k] += x1 * r1[k];
      s2[k] += x2 * r2[k];
      s3[k] += x3 * r3[k];
    }
  }
  for (; c < n; ++c)
    for (int64_t k = 0; k < kWindowLanes; ++k) s0[k] += x[c * x_stride] * rows[c * row_stride + k];
  for (int64_t k = 0; k < kWindowLanes; ++k) out[k] = (s0[k] + s1[k]) + (s2[k] + s3[k]);
}

}  // namespace igev_ext::cpu
