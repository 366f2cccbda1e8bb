// Copies between tensor rows and dense accumulation-type buffers: the CPU
// kernels work on rows (b, ., h, :) converted once to fp32 (fp64 for fp64), and
// write their fp32 results back in the tensor's type.
#pragma once

#include <algorithm>
#include <cstdint>
#include <type_traits>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace igev_ext::cpu {

// dst[r * width + w] = src[r * stride + w * w_stride] for r < rows, w < width (-O3 versions the loop
// for w_stride 1, so contiguous rows copy vectorised).
template <typename scalar_t, typename acc_t>
void load_rows(acc_t* dst, const scalar_t* src, int64_t rows, int64_t stride, int64_t width, int64_t w_stride = 1) {
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t w = 0; w < width; ++w) dst[r * width + w] = static_cast<acc_t>(src[r * stride + w * w_stride]);
}

// dst[r * stride + w] = src[r * width + w] for r < rows, w < width.
template <typename scalar_t, typename acc_t>
void store_rows(scalar_t* dst, const acc_t* src, int64_t rows, int64_t stride, int64_t width) {
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t w = 0; w < width; ++w) dst[r * stride + w] = static_cast<scalar_t>(src[r * width + w]);
}

// dst[r * stride + w] += src[r * src_stride + w] for r < rows, w < width (a gradient accumulated in place;
// src_stride 0: width).
template <typename acc_t>
void add_rows(acc_t* dst, const acc_t* src, int64_t rows, int64_t stride, int64_t width, int64_t src_stride = 0) {
  if (src_stride == 0) src_stride = width;
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t w = 0; w < width; ++w) dst[r * stride + w] += src[r * src_stride + w];
}

// dst[r * stride + w] = 0 for r < rows, w < width.
template <typename acc_t>
void zero_rows(acc_t* dst, int64_t rows, int64_t stride, int64_t width) {
  for (int64_t r = 0; r < rows; ++r) std::fill(dst + r * stride, dst + r * stride + width, acc_t(0));
}

// store_rows with non-temporal (streaming) stores where the target has them (x86-64: SSE2) for fp32
// and fp64 rows: for outputs written once, far larger than the caches, into memory already mapped (the
// lookups' outputs, which the allocator hands back every iteration), a streaming store of a whole
// cache line does not read the line first (a third of the traffic). Memory touched for the first time
// (a fresh allocation past the allocator's mmap threshold, as the volume gradients) is better written
// plainly: the page fault leaves its zeroed lines in the cache. Only whole 64-byte lines are streamed:
// a row's partial lines at either end, shared with its neighbours, take plain stores (a partly
// streamed line is flushed with a partial write). A thread ends its streaming with stream_fence().
template <typename scalar_t, typename acc_t>
void stream_rows(scalar_t* dst, const acc_t* src, int64_t rows, int64_t stride, int64_t width) {
#if defined(__SSE2__)
  if constexpr (std::is_same_v<scalar_t, acc_t> && (std::is_same_v<acc_t, float> || std::is_same_v<acc_t, double>)) {
    constexpr int64_t kVector = 16 / sizeof(acc_t), kLine = 64 / sizeof(acc_t);  // elements per store, per line
    for (int64_t r = 0; r < rows; ++r) {
      scalar_t* out = dst + r * stride;
      const acc_t* in = src + r * width;
      int64_t w = 0;
      for (; w < width && reinterpret_cast<std::uintptr_t>(out + w) % 64 != 0; ++w) out[w] = in[w];
      for (const int64_t lines_end = w + (width - w) / kLine * kLine; w < lines_end; w += kVector) {
        if constexpr (std::is_same_v<acc_t, float>) _mm_stream_ps(out + w, _mm_loadu_ps(in + w));
        else _mm_stream_pd(out + w, _mm_loadu_pd(in + w));
      }
      for (; w < width; ++w) out[w] = in[w];
    }
    return;
  }
#endif
  store_rows(dst, src, rows, stride, width);
}

// Orders the streaming stores of a thread before anything it does next; once per parallel chunk (a fence
// per row would wait for every row's stores to drain).
inline void stream_fence() {
#if defined(__SSE2__)
  _mm_sfence();
#endif
}

}  // namespace igev_ext::cpu
