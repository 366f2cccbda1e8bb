// One-thread-per-element launches. 1-D: int64 grid-stride loops, so element
// counts past 2^31 index correctly and the grid stays bounded. Pixel grids: x
// over the H * W pixels of a plane, y and z over (channel, batch)-like indices
// that kernels decode once per block (no per-thread int64 division); y and z are
// capped at the hardware limit and looped over beyond it.
#pragma once

#include <algorithm>
#include <cstdint>

namespace igev_ext {
namespace {

constexpr int kElementThreads = 256;

inline unsigned int element_blocks(int64_t n) {
  return static_cast<unsigned int>(std::min<int64_t>((n + kElementThreads - 1) / kElementThreads, int64_t(1) << 30));
}

constexpr int64_t kMaxGridYZ = 65535;

inline dim3 pixel_grid(int64_t pixels, int64_t rows, int64_t planes) {
  return dim3(static_cast<unsigned int>((pixels + kElementThreads - 1) / kElementThreads),
              static_cast<unsigned int>(std::min(rows, kMaxGridYZ)), static_cast<unsigned int>(std::min(planes, kMaxGridYZ)));
}

#define IGEV_EXT_GRID_Y_LOOP(row, rows) for (int64_t row = blockIdx.y; row < (rows); row += gridDim.y)
#define IGEV_EXT_GRID_Z_LOOP(plane, planes) for (int64_t plane = blockIdx.z; plane < (planes); plane += gridDim.z)

#define IGEV_EXT_GRID_STRIDE_LOOP(index, n)                                            \
  for (int64_t index = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; index < (n); \
       index += int64_t(blockDim.x) * gridDim.x)

}  // namespace
}  // namespace igev_ext
