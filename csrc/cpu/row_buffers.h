// Copies of feature/gradient rows into dense accumulation-type buffers: the
// CPU kernels work on rows (b, ., h, :) converted once to fp32 (fp64 for fp64).
#pragma once

#include <cstdint>

namespace igev_ext::cpu {

// dst[r * width + w] = src[r * stride + w] for r < rows, w < width.
template <typename scalar_t, typename acc_t>
void load_rows(acc_t* dst, const scalar_t* src, int64_t rows, int64_t stride, int64_t width) {
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t w = 0; w < width; ++w) dst[r * width + w] = static_cast<acc_t>(src[r * stride + w]);
}

}  // namespace igev_ext::cpu
