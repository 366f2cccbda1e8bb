// One-thread-per-element launches: 1-D grids with int64 grid-stride loops, so
// element counts past 2^31 index correctly and the grid size stays bounded.
#pragma once

#include <algorithm>
#include <cstdint>

namespace igev_ext {
namespace {

constexpr int kElementThreads = 256;

inline unsigned int element_blocks(int64_t n) {
  return static_cast<unsigned int>(std::min<int64_t>((n + kElementThreads - 1) / kElementThreads, int64_t(1) << 30));
}

#define IGEV_EXT_GRID_STRIDE_LOOP(index, n)                                            \
  for (int64_t index = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; index < (n); \
       index += int64_t(blockDim.x) * gridDim.x)

}  // namespace
}  // namespace igev_ext
