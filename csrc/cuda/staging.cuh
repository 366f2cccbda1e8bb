// Shared-memory staging and 4-wide vector access for the CUDA kernels.
#pragma once

#include <cstdint>

namespace igev_ext {
namespace {

template <typename scalar_t>
struct alignas(4 * sizeof(scalar_t)) Pack4 {
  scalar_t v[4];
};

template <typename T>
__device__ __forceinline__ void load4(T* dst, const T* src) {
  const Pack4<T> p = *reinterpret_cast<const Pack4<T>*>(src);
#pragma unroll
  for (int k = 0; k < 4; ++k) dst[k] = p.v[k];
}

// dst[r * dst_stride + x] = src[r * src_stride + start + x] as acc_t for r < rows, x < count (count % 4 == 0),
// zero where start + x is outside [0, W). `vector` allows 4-wide global loads; it needs W % 4 == 0,
// start % 4 == 0 and src aligned to 4 elements.
template <typename scalar_t, typename acc_t>
__device__ __forceinline__ void stage_rows(acc_t* dst, int dst_stride, const scalar_t* __restrict__ src,
                                           int64_t src_stride, int rows, int64_t start, int count, int64_t W,
                                           bool vector, int tid, int threads) {
  const int quads = count / 4;
  for (int i = tid; i < rows * quads; i += threads) {
    const int r = i / quads, q = i % quads;
    const int64_t w = start + 4 * q;
    const scalar_t* s = src + r * src_stride + w;
    Pack4<acc_t> out;
    if (vector && w >= 0 && w + 3 < W) {
      const Pack4<scalar_t> p = *reinterpret_cast<const Pack4<scalar_t>*>(s);
#pragma unroll
      for (int k = 0; k < 4; ++k) out.v[k] = static_cast<acc_t>(p.v[k]);
    } else {
#pragma unroll
      for (int k = 0; k < 4; ++k) out.v[k] = (w + k >= 0 && w + k < W) ? static_cast<acc_t>(s[k]) : acc_t(0);
    }
    *reinterpret_cast<Pack4<acc_t>*>(dst + r * dst_stride + 4 * q) = out;
  }
}

// dst[k] = src[k] as acc_t for k < min(4, available); a single 4-wide load when `vector` and 4 are there.
template <typename scalar_t, typename acc_t>
__device__ __forceinline__ void load4_converted(acc_t* dst, const scalar_t* __restrict__ src, int64_t available,
                                                bool vector) {
  if (vector && available >= 4) {
    const Pack4<scalar_t> p = *reinterpret_cast<const Pack4<scalar_t>*>(src);
#pragma unroll
    for (int k = 0; k < 4; ++k) dst[k] = static_cast<acc_t>(p.v[k]);
  } else {
#pragma unroll
    for (int k = 0; k < 4; ++k)
      if (k < available) dst[k] = static_cast<acc_t>(src[k]);
  }
}

// row[w + k] = p.v[k] for w + k < W, k < 4; a single 4-wide store when `vector` (W % 4 == 0, row aligned to 4
// elements and w a multiple of 4).
template <typename scalar_t>
__device__ __forceinline__ void store4(scalar_t* __restrict__ row, int64_t w, const Pack4<scalar_t>& p, int64_t W,
                                       bool vector) {
  if (vector) {
    *reinterpret_cast<Pack4<scalar_t>*>(row + w) = p;
  } else {
#pragma unroll
    for (int k = 0; k < 4; ++k)
      if (w + k < W) row[w + k] = p.v[k];
  }
}

inline bool aligned4(const void* ptr, int64_t element_size) {
  return reinterpret_cast<uintptr_t>(ptr) % (4 * element_size) == 0;
}

}  // namespace
}  // namespace igev_ext
