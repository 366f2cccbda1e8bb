// The host side of a launch's dynamic shared memory past kDefaultDynamicSharedBytes (dynamic_shared.cuh): what the
// current device allows a block, and the kernel's opt-in to it. The opt-in raises the kernel's limit to the device's
// once rather than to each launch's size: the attribute is the process's, so per-launch values could race between
// host threads launching different shapes.
#pragma once

#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAFunctions.h>
#include <cuda_runtime.h>

#include <cstdint>

#include "dynamic_shared.cuh"

namespace igev_ext {

// The most dynamic shared memory a block may use on the current device, opted in (48 KiB before sm_70, 64 KiB on
// sm_75, 227 KiB on sm_90).
inline int64_t device_dynamic_shared_limit() {
  int limit = 0;
  C10_CUDA_CHECK(cudaDeviceGetAttribute(&limit, cudaDevAttrMaxSharedMemoryPerBlockOptin, c10::cuda::current_device()));
  return limit;
}

// Lets `kernel` launch with `bytes` of dynamic shared memory (at most device_dynamic_shared_limit()).
template <typename Kernel>
void opt_in_dynamic_shared(Kernel kernel, int64_t bytes) {
  if (bytes > kDefaultDynamicSharedBytes)
    C10_CUDA_CHECK(cudaFuncSetAttribute(kernel, cudaFuncAttributeMaxDynamicSharedMemorySize,
                                        static_cast<int>(device_dynamic_shared_limit())));
}

}  // namespace igev_ext
