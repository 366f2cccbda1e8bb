// The inner loops of the CPU kernels over contiguous rows: a[i] += x[i] * y[i],
// a[i] += s * x[i] and sum_i x[i] * y[i]. Each is built once per instruction set
// (AVX-512, AVX2, baseline) and chosen at load time, so the library stays
// portable while the hot loops are vectorised.
#pragma once

#include <cstdint>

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

}  // namespace igev_ext::cpu
