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

// Sequential sum (no reassociation without -ffast-math): the same order on every run.
IGEV_EXT_TARGET_CLONES inline float dot(const float* __restrict x, const float* __restrict y, int64_t n) {
  float sum = 0;
  for (int64_t i = 0; i < n; ++i) sum += x[i] * y[i];
  return sum;
}

IGEV_EXT_TARGET_CLONES inline double dot(const double* __restrict x, const double* __restrict y, int64_t n) {
  double sum = 0;
  for (int64_t i = 0; i < n; ++i) sum += x[i] * y[i];
  return sum;
}

}  // namespace igev_ext::cpu
