// The taps of a lookup of radius r: positions -r..r, 2r + 1 of them (docs/ops.md §4). The one place the
// count is derived; ATen-free, so the CPU kernels, the CUDA device code and its CPU emulation
// (tests/cuda_emulation) all include it. A window of taps reads taps(r) + 1 bins: each tap interpolates
// between two neighbours, and neighbouring taps share one.
#pragma once

#include <cstdint>

#if defined(__CUDACC__)
#define IGEV_EXT_HOST_DEVICE __host__ __device__
#else
#define IGEV_EXT_HOST_DEVICE
#endif

namespace igev_ext {

IGEV_EXT_HOST_DEVICE constexpr int64_t taps(int64_t radius) { return 2 * radius + 1; }

}  // namespace igev_ext
