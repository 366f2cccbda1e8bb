// The block's dynamic shared memory (the launch's third <<<>>> argument), 16-byte aligned, and what a launch
// may ask for without opting in. The accessor is nvcc's only: the CPU emulation of the kernels
// (tests/cuda_emulation/emulation.h) provides its own.
#pragma once

#include <cstdint>

namespace igev_ext {
namespace {

// Above this a kernel must opt in (cudaFuncAttributeMaxDynamicSharedMemorySize) before its launch.
constexpr int64_t kDefaultDynamicSharedBytes = 48 * 1024;

#if defined(__CUDACC__)
__device__ __forceinline__ unsigned char* dynamic_shared_memory() {
  extern __shared__ __align__(16) unsigned char smem[];
  return smem;
}
#endif

}  // namespace
}  // namespace igev_ext
