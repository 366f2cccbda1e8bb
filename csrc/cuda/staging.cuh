// Shared-memory staging and 4-wide vector access for the CUDA kernels.
#pragma once

#include <cstdint>
#include <type_traits>

namespace igev_ext {
namespace {

// How a kernel reaches the rows of W pixels it reads and writes: chosen once per launch by the host
// (the alignment of every row it touches) and fixed in the kernel as a template constant, so the
// per-access branches of a block-uniform choice compile away.
enum class RowLayout {
  kScalar,   // one element at a time: W % 4 != 0 or a base pointer not 4-element aligned
  kVector4,  // 4-wide loads and stores (Pack4): W % 4 == 0 and every row 4-element aligned
  kPairs8,   // kVector4, and 2-byte outputs stored 8 pixels at a time by lane pairs (16-byte stores):
             // W % 8 == 0 and the output 8-element aligned
};

// Calls f(std::integral_constant<RowLayout, L>{}) with the layout the flags allow: kPairs8 only for 2-byte
// scalars (wider ones fill a 16-byte store with 4 pixels already). The one switch from host flags to
// kernel constants.
template <typename scalar_t, typename F>
void dispatch_row_layout(bool vector4, bool pairs8, F&& f) {
  if (!vector4) return f(std::integral_constant<RowLayout, RowLayout::kScalar>{});
  if constexpr (sizeof(scalar_t) == 2)
    if (pairs8) return f(std::integral_constant<RowLayout, RowLayout::kPairs8>{});
  f(std::integral_constant<RowLayout, RowLayout::kVector4>{});
}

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
