// Grids of the block-tiled volume kernels, sized in int64 so that the host entry can check them
// against the hardware limits (check_cuda_grid) before it launches; ATen-free, as the kernel headers.
#pragma once

#include <cstdint>
#include <limits>

namespace igev_ext {
namespace {

__host__ __device__ inline int64_t ceil_div(int64_t a, int64_t b) { return (a + b - 1) / b; }

struct TileGrid {
  int64_t x, y = 1, z = 1;
  bool fits() const { return x <= std::numeric_limits<int32_t>::max() && y <= 65535 && z <= 65535; }
  dim3 dims() const { return dim3(static_cast<unsigned>(x), static_cast<unsigned>(y), static_cast<unsigned>(z)); }
};

}  // namespace
}  // namespace igev_ext
