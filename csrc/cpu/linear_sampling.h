// 1-D linear sampling of a pyramid level with zero padding (SPEC.md §4), as
// F.grid_sample(align_corners=True, padding_mode='zeros') on an [N, C, 1, len]
// image: level l bin j is the mean of line[2^l j + m], m < 2^l (avg-pool 2, l
// times, floor for odd lengths); x samples (1-a) P[i] + a P[i+1], i = floor(x),
// each term dropped outside [0, len >> l).
#pragma once

#include <cmath>
#include <cstdint>

namespace igev_ext::cpu {

// T: the accumulation type (float; double for double inputs, so float64 gradchecks are exact).
template <typename T, typename Line>
inline T pooled_bin(const Line& line, int64_t len, int64_t level, int64_t j) {
  if (j < 0 || j >= (len >> level)) return T(0);
  const int64_t size = int64_t(1) << level;
  T sum = T(0);
  for (int64_t m = 0; m < size; ++m) sum += line(j * size + m);
  return sum / static_cast<T>(size);
}

// Positions this far out (or NaN) touch no bin; also keeps the float -> int64 conversion defined.
template <typename T>
inline bool outside_any_line(T x) { return !(std::fabs(x) < T(1e15)); }

template <typename T, typename Line>
inline T sample_level(const Line& line, int64_t len, int64_t level, T x) {
  if (outside_any_line(x)) return T(0);
  const T i = std::floor(x);
  const T a = x - i;
  const int64_t j = static_cast<int64_t>(i);
  return (T(1) - a) * pooled_bin<T>(line, len, level, j) + a * pooled_bin<T>(line, len, level, j + 1);
}

// Adds the gradient of sample_level(x) scaled by g into grad_line (len values).
template <typename T>
inline void sample_level_backward(T* grad_line, int64_t len, int64_t level, T x, T g) {
  if (outside_any_line(x)) return;
  const T i = std::floor(x);
  const T a = x - i;
  const int64_t j = static_cast<int64_t>(i), size = int64_t(1) << level, bins = len >> level;
  const T share[2] = {(T(1) - a) * g / static_cast<T>(size), a * g / static_cast<T>(size)};
  for (int e = 0; e < 2; ++e) {
    const int64_t bin = j + e;
    if (bin < 0 || bin >= bins) continue;
    for (int64_t m = 0; m < size; ++m) grad_line[bin * size + m] += share[e];
  }
}

// Calls fn(level, tap, i, a) for every level l < levels and tap t = -radius..radius (tap = t + radius) of
// a correlation lookup of pixel w: position x = w / 2^l - disp / 2^l + t = i + a, 0 <= a < 1. Taps
// whose position touches no bin (far out, or NaN) are skipped.
template <typename T, typename Fn>
inline void for_each_corr_tap(int64_t w, T disp, int64_t levels, int64_t radius, Fn&& fn) {
  for (int64_t l = 0; l < levels; ++l) {
    const T size = static_cast<T>(int64_t(1) << l);
    const T base = static_cast<T>(w) / size - disp / size;
    for (int64_t t = -radius; t <= radius; ++t) {
      const T x = base + static_cast<T>(t);
      if (outside_any_line(x)) continue;
      const T f = std::floor(x);
      fn(l, t + radius, static_cast<int64_t>(f), x - f);
    }
  }
}

}  // namespace igev_ext::cpu
