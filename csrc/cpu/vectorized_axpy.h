// a[i] += x[i] * y[i] over contiguous rows: the one inner loop of the CPU
// kernels. Built once per instruction set (AVX-512, AVX2, baseline) and chosen
// at load time, so the wheel stays portable while the hot loop is vectorised.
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

}  // namespace igev_ext::cpu
