// Runs sync-free CUDA kernels on the CPU: the CUDA keywords become plain C++, and a launch runs
// every thread of every block one after another with blockIdx / threadIdx set. Only for kernels
// with no shared memory, barriers or warp shuffles, whose threads cannot see one another.
#pragma once

#include <cmath>
#include <cstdint>

using std::fabs;
using std::floor;
using std::isfinite;

struct dim3 {
  unsigned int x, y, z;
  dim3(unsigned int x_ = 1, unsigned int y_ = 1, unsigned int z_ = 1) : x(x_), y(y_), z(z_) {}
};

inline dim3 blockIdx, threadIdx, blockDim, gridDim;

#define __global__
#define __device__
#define __host__
#define __forceinline__ inline
#define __restrict__
#define __launch_bounds__(threads)

template <typename Kernel, typename... Args>
void emulate_launch(dim3 grid, unsigned int threads, Kernel kernel, Args... args) {
  gridDim = grid, blockDim = dim3(threads);
  for (unsigned int z = 0; z < grid.z; ++z)
    for (unsigned int y = 0; y < grid.y; ++y)
      for (unsigned int x = 0; x < grid.x; ++x)
        for (unsigned int t = 0; t < threads; ++t) {
          blockIdx = dim3(x, y, z), threadIdx = dim3(t);
          kernel(args...);
        }
}
