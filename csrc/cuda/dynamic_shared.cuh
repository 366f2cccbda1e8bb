// The block's dynamic shared memory (the launch's third <<<>>> argument), 16-byte aligned. Under nvcc
// only: the CPU emulation of the kernels (tests/cuda_emulation/emulation.h) provides its own.
#pragma once

#if defined(__CUDACC__)
namespace igev_ext {
namespace {

__device__ __forceinline__ unsigned char* dynamic_shared_memory() {
  extern __shared__ __align__(16) unsigned char smem[];
  return smem;
}

}  // namespace
}  // namespace igev_ext
#endif
