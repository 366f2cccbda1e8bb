// Device side of docs/ops.md §4's 1-D linear sampling (csrc/cpu/linear_sampling.h is
// the CPU twin): zero padding, level l bin j the mean of line[2^l j + m], m < 2^l.
// A pixel's 2r + 1 taps at one level sit at x + k, k = 0..2r (x the position of
// tap -r): they share the fractional weight a and read bins first .. first + 2r + 1.
#pragma once

#include <cmath>
#include <cstdint>

#include "../taps.h"

namespace igev_ext {
namespace {

template <typename T>
struct TapWindow {
  int64_t first;  // bin interpolated by tap -r with weight 1 - a
  T a;
  bool valid;     // false for positions far out (or NaN): every tap reads zeros, no gradient
};

// x: the position of tap -r. Positions this far out touch no bin; the bound also keeps the
// float -> int64 conversion defined.
template <typename T>
__device__ __forceinline__ TapWindow<T> tap_window(T x) {
  if (!(fabs(x) < T(1e15))) return {0, T(0), false};
  const T f = floor(x);
  return {static_cast<int64_t>(f), x - f, true};
}

// What every tap of an invalid window reads: zero far out (zero padding), NaN for a NaN or infinite
// position, which grid_sample propagates too.
template <typename T>
__device__ __forceinline__ T invalid_tap_value(T x) {
  return isfinite(x) ? T(0) : x - x;  // inf - inf and NaN - NaN are NaN
}

// Mean of the 2^level samples of bin j of a line, read(i) giving sample i; 0 outside [0, bins).
// kSize: 2^level known at compile time (0: not), so that a caller's unrolled loop of bins issues its reads together.
template <typename acc_t, int kSize = 0, typename Read>
__device__ __forceinline__ acc_t pooled_bin(const Read& read, int64_t bins, int64_t level, int64_t j) {
  if (j < 0 || j >= bins) return acc_t(0);
  const int64_t size = kSize > 0 ? kSize : int64_t(1) << level;
  acc_t sum = acc_t(0);
#pragma unroll
  for (int64_t m = 0; m < size; ++m) sum += read(j * size + m);
  return sum / static_cast<acc_t>(size);
}

// d(taps)/d(bin first + k), k = 0..taps, from the taps' output gradients grad(t):
// tap k weighs the bin by 1 - a, tap k - 1 by a.
template <typename acc_t, typename Grad>
__device__ __forceinline__ acc_t bin_gradient(acc_t a, int64_t k, int64_t taps, const Grad& grad) {
  acc_t sum = acc_t(0);
  if (k < taps) sum += (acc_t(1) - a) * grad(k);
  if (k > 0) sum += a * grad(k - 1);
  return sum;
}

}  // namespace
}  // namespace igev_ext
