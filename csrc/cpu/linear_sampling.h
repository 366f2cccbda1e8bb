// 1-D linear sampling of a pyramid level with zero padding (docs/ops.md §4), as
// F.grid_sample(align_corners=True, padding_mode='zeros') on an [N, C, 1, len]
// image: level l bin j is the mean of line[2^l j + m], m < 2^l (avg-pool 2, l
// times, floor for odd lengths); x samples (1-a) P[i] + a P[i+1], i = floor(x),
// each term dropped outside [0, len >> l).
//
// A lookup's 2r + 1 taps sit at x + t, t = 0..2r (x the position of tap -r): they share the
// fractional weight a of x and read the 2r + 2 consecutive bins floor(x) + k, k = 0..2r+1, the
// lookup's window. The kernels work a row of pixels at a time: the window of every pixel
// (TapWindows), its bins gathered into a [2r + 2][W] buffer (w fastest, gather_windows), then each
// tap is one contiguous vector loop over the row (interpolate_taps, vectorized_loops.h).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <type_traits>
#include <vector>

#include "../taps.h"
#include "row_buffers.h"
#include "vectorized_loops.h"

namespace igev_ext::cpu {

// Positions this far out (or NaN) touch no bin; also keeps the float -> int64 conversion defined.
template <typename T>
inline bool outside_any_line(T x) { return !(std::fabs(x) < T(1e15)); }

// The windows of one row of lookups into a level of `bins` bins. T: the accumulation type (float;
// double for double inputs, so float64 gradchecks are exact).
template <typename T>
struct TapWindows {
  using Index = typename Lanes<T>::Index;
  static constexpr int64_t kGroup = Lanes<T>::count;  // pixels per vector group
  // A group whose windows start more than this many bins apart (a ragged disparity row) is gathered
  // pixel by pixel: the vector gather reads every bin row between, and beyond this spread that costs
  // more than the pixels' scalar loads.
  static constexpr int64_t kMaxSpread = kGroup;
  static constexpr Index kEmpty = std::numeric_limits<Index>::min() / 2;  // rel of an empty window: never a slot

  int64_t slots, bins = 0;     // 2r + 2 bins per window
  std::vector<int64_t> first;  // bin of slot 0, clamped to [-slots, bins]: a window outside the level stays so
  std::vector<int64_t> begin;  // slots k in [begin, end) lie in the level (0 <= first + k < bins); the others read 0
  std::vector<int64_t> end;
  // a; where no bin is touched, 0 for a finite position (every tap an exact 0) and NaN for a NaN or infinite
  // one (every tap NaN; the gradients stay 0: the window is empty).
  std::vector<T> weight;
  // The row as groups of kGroup pixels for the vector gather (none until group(), or if the row is shorter):
  // group g is pixels [origin[g], origin[g] + kGroup), origins on the 64-byte boundaries of the lines (each
  // group's vector loads then touch one cache line, not two), plus a group at each end of the row where it
  // is not on a boundary (it repeats pixels of its neighbour, which both write alike). Its non-empty
  // windows start in [low, high] (low > high: none), lane i at low + rel[g * kGroup + i] (kEmpty: an
  // empty window).
  std::vector<int64_t> origin, low, high;
  std::vector<Index> rel;

  TapWindows(int64_t width, int64_t radius)
      : slots(taps(radius) + 1), first(width), begin(width), end(width), weight(width), origin(width / kGroup + 2),
        low(origin.size()), high(origin.size()), rel(origin.size() * kGroup) {}

  int64_t width() const { return static_cast<int64_t>(first.size()); }
  int64_t groups() const { return groups_; }
  bool spread(int64_t g) const { return high[g] - low[g] > kMaxSpread; }

  // Every pixel w of the row, tap -r at position x_of(w); no groups.
  template <typename Position>
  void assign(int64_t bins_, Position&& x_of) {
    bins = bins_;
    for (int64_t w = 0; w < width(); ++w) set(w, x_of(w));
    groups_ = 0;
  }

  // The groups of the assigned windows, for lines contiguous in w whose pixel 0 is at `row`.
  template <typename scalar_t>
  void group(const scalar_t* row) {
    groups_ = 0;
    if (width() < kGroup) return;
    const int64_t phase = static_cast<int64_t>(reinterpret_cast<std::uintptr_t>(row) % 64) / sizeof(scalar_t);
    const int64_t aligned = (kGroup - phase % kGroup) % kGroup;  // the first pixel on a 64-byte boundary
    if (aligned > 0) origin[groups_++] = 0;
    for (int64_t w0 = aligned; w0 + kGroup <= width(); w0 += kGroup) origin[groups_++] = w0;
    if (origin[groups_ - 1] + kGroup < width()) origin[groups_++] = width() - kGroup;
    for (int64_t g = 0; g < groups_; ++g) {
      const int64_t w0 = origin[g];
      low[g] = bins + slots;
      high[g] = -slots - 1;
      for (int64_t w = w0; w < w0 + kGroup; ++w)
        if (begin[w] < end[w]) {
          low[g] = std::min(low[g], first[w]);
          high[g] = std::max(high[g], first[w]);
        }
      for (int64_t i = 0; i < kGroup; ++i)
        rel[g * kGroup + i] = begin[w0 + i] < end[w0 + i] ? static_cast<Index>(first[w0 + i] - low[g]) : kEmpty;
    }
  }

 private:
  int64_t groups_ = 0;

  void set(int64_t w, T x) {
    if (outside_any_line(x)) {
      first[w] = bins;
      begin[w] = end[w] = 0;
      weight[w] = std::isfinite(x) ? T(0) : x - x;  // far out: zero padding; NaN or inf: NaN, as grid_sample
      return;
    }
    const T f = std::floor(x);
    first[w] = std::clamp(static_cast<int64_t>(f), -slots, bins);
    begin[w] = std::clamp(-first[w], int64_t(0), slots);
    end[w] = std::clamp(bins - first[w], int64_t(0), slots);
    weight[w] = x - f;
  }
};

// Pixel w of a row looks up correlation level l at x = w / 2^l - disp / 2^l - r (tap -r): the row's windows.
template <typename T>
void set_corr_windows(TapWindows<T>& windows, const T* disp_row, int64_t level, int64_t radius, int64_t bins) {
  const T size = static_cast<T>(int64_t(1) << level);
  windows.assign(bins,
                 [&](int64_t w) { return static_cast<T>(w) / size - disp_row[w] / size - static_cast<T>(radius); });
}

// Widens [lo[w / kPixels], hi[w / kPixels]) to the line elements each pixel w's windows of `level` touch (2^l
// elements per pooled bin): the touched elements of runs of kPixels pixels, the only ones a backward's
// in-place accumulation adds to.
template <int64_t kPixels, typename T>
void widen_touched(int64_t* lo, int64_t* hi, const TapWindows<T>& windows, int64_t level) {
  for (int64_t w = 0; w < windows.width(); ++w) {
    const int64_t first = (windows.first[w] + windows.begin[w]) << level;
    const int64_t last = (windows.first[w] + windows.end[w]) << level;
    const int64_t run = w / kPixels;
    if (first < last) lo[run] = std::min(lo[run], first), hi[run] = std::max(hi[run], last);
  }
}

// A hint to fetch the cache line holding p (GCC/Clang; nothing elsewhere).
inline void prefetch(const void* p) {
#if defined(__GNUC__)
  __builtin_prefetch(p);
#endif
}

// Runs fn(size) with size = 2^level, a compile-time constant for levels 0 and 1 (the models' two
// levels), so the pooling loops over m < size unroll.
template <typename Fn>
inline void with_pool_size(int64_t level, Fn&& fn) {
  if (level == 0) fn(std::integral_constant<int64_t, 1>{});
  else if (level == 1) fn(std::integral_constant<int64_t, 2>{});
  else fn(int64_t(1) << level);
}

// window[k * W + w] = level-`level` bin first[w] + k of pixel w's line, 0 outside the level, for pixels
// [w0, w1), one pixel at a time. The line of pixel w starts at lines + w * pixel_stride, its elements
// bin_stride apart (any layout).
template <typename T, typename scalar_t>
void gather_pixel_windows(T* window, const scalar_t* lines, int64_t pixel_stride, int64_t bin_stride, int64_t level,
                          const TapWindows<T>& windows, int64_t w0, int64_t w1) {
  constexpr int64_t kAhead = 8;
  const int64_t W = windows.width(), slots = windows.slots;
  with_pool_size(level, [&](auto size) {
    const T mean = T(1) / static_cast<T>(size);  // exact: a power of two
    for (int64_t w = w0; w < w1; ++w) {
      // The two ends of the window kAhead pixels on are requested now: pixel lines lie far apart (the stored
      // correlation's are W2 elements), where no hardware prefetcher follows.
      if (const int64_t ahead = w + kAhead; ahead < w1 && windows.begin[ahead] < windows.end[ahead]) {
        const scalar_t* line = lines + ahead * pixel_stride;
        const int64_t first = windows.first[ahead];
        prefetch(line + (first + windows.begin[ahead]) * size * bin_stride);
        prefetch(line + ((first + windows.end[ahead]) * size - 1) * bin_stride);
      }
      const scalar_t* line = lines + w * pixel_stride;
      const int64_t first = windows.first[w], begin = windows.begin[w], end = windows.end[w];
      for (int64_t k = 0; k < begin; ++k) window[k * W + w] = T(0);
      for (int64_t k = begin; k < end; ++k) {
        const scalar_t* bin = line + (first + k) * size * bin_stride;
        T sum = static_cast<T>(bin[0]);
        for (int64_t m = 1; m < size; ++m) sum += static_cast<T>(bin[m * bin_stride]);
        window[k * W + w] = sum * mean;
      }
      for (int64_t k = end; k < slots; ++k) window[k * W + w] = T(0);
    }
  });
}

// The same for the whole row. On AVX-512 and AVX2 CPUs, grouped windows (TapWindows::group) over lines
// contiguous in w (pixel_stride 1) of the accumulation type, of any radius, take the vector gather by groups
// of pixels (vectorized_loops.h); groups of ragged windows and every other case go pixel by pixel.
template <typename T, typename scalar_t>
void gather_windows(T* window, const scalar_t* lines, int64_t pixel_stride, int64_t bin_stride, int64_t level,
                    const TapWindows<T>& windows) {
  using Windows = TapWindows<T>;
  const int64_t W = windows.width();
#if IGEV_EXT_AVX512_KERNELS
  if constexpr (std::is_same_v<T, scalar_t>) {
    if (pixel_stride == 1 && windows.groups() > 0 && (cpu_has_avx512() || cpu_has_avx2())) {
      with_pool_size(level, [&](auto size) {
        const auto gather = cpu_has_avx512() ? gather_window_lanes<T, decltype(size)>
                                             : gather_window_lanes_avx2<T, decltype(size)>;
        gather(window, W, lines, bin_stride, size, windows.bins, windows.slots, windows.origin.data(),
               windows.low.data(), windows.high.data(), windows.rel.data(), windows.groups(), Windows::kMaxSpread);
      });
      for (int64_t g = 0; g < windows.groups(); ++g)
        if (windows.spread(g)) {
          const int64_t w0 = windows.origin[g];
          gather_pixel_windows(window, lines, 1, bin_stride, level, windows, w0, w0 + Windows::kGroup);
        }
      return;
    }
  }
#endif
  gather_pixel_windows(window, lines, pixel_stride, bin_stride, level, windows, 0, W);
}

// The 2r + 1 tap rows of a row of lookups from its windows, streamed to the output rows y + t * y_stride
// (the thread ends with stream_fence): in one pass on AVX-512 and AVX2 CPUs (stream_taps), else
// interpolate_taps into `taps` ([2r + 1][W], in cache) and stream_rows.
template <typename T>
void write_taps(T* y, int64_t y_stride, const T* window, const TapWindows<T>& windows, T* taps) {
  const int64_t W = windows.width(), count = windows.slots - 1;
#if IGEV_EXT_AVX512_KERNELS
  if (cpu_has_avx512()) return stream_taps(y, y_stride, window, windows.weight.data(), count, W);
  if (cpu_has_avx2() && cpu_has_fma()) return stream_taps_avx2(y, y_stride, window, windows.weight.data(), count, W);
#endif
  interpolate_taps(taps, W, window, windows.weight.data(), count, W);
  stream_rows(y, taps, count, y_stride, W);
}

// The adjoint of gather_windows: the line elements of pixel w (here in the accumulation type) get
// the window's gradient window[k * W + w], each pooled bin's share spread evenly over its 2^l elements.
template <typename T>
void scatter_windows(T* lines, int64_t pixel_stride, int64_t bin_stride, int64_t level, const TapWindows<T>& windows,
                     const T* window) {
  const int64_t W = windows.width();
  with_pool_size(level, [&](auto size) {
    const T mean = T(1) / static_cast<T>(size);
    for (int64_t w = 0; w < W; ++w) {
      T* line = lines + w * pixel_stride;
      const int64_t first = windows.first[w];
      for (int64_t k = windows.begin[w]; k < windows.end[w]; ++k) {
        const T share = window[k * W + w] * mean;
        T* bin = line + (first + k) * size * bin_stride;
        for (int64_t m = 0; m < size; ++m) bin[m * bin_stride] += share;
      }
    }
  });
}

}  // namespace igev_ext::cpu
