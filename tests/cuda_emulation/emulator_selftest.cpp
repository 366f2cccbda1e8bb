// Checks of emulation.h itself, a case per run (tests/test_cuda_volume_kernels_emulated.py): `reduce` must
// print the right block sums, `race` what thread 1 read under thread order and under the reverse order
// (the race shows as a difference), `poison` what a block reads of shared memory no thread of it wrote;
// every other case must stop the launch, and the program prints the emulator's message and fails.
#include "emulation.h"

#include <cstring>

namespace {

constexpr int kThreads = 64;

// A block's sum of 1..64 through shared memory and shuffles, written by thread 0: 2080 per block.
__global__ void block_sum(int* out) {
  __shared__ int s_warp[kThreads / 32];
  int value = static_cast<int>(threadIdx.x) + 1;
  for (int offset = 16; offset > 0; offset /= 2) value += __shfl_down_sync(0xffffffffu, value, offset);
  if (threadIdx.x % 32 == 0) s_warp[threadIdx.x / 32] = value;
  __syncthreads();
  if (threadIdx.x == 0) out[blockIdx.x] = s_warp[0] + s_warp[1];
}

// Thread 1 reads what thread 0 writes with no barrier between: what it sees depends on the schedule.
__global__ void racy_read(int* out) {
  __shared__ int s_value;
  if (threadIdx.x == 0) s_value = 0;
  __syncthreads();
  if (threadIdx.x == 0) s_value = 1;
  if (threadIdx.x == 1) *out = s_value;
}

// Block 0 writes its shared value; block 1 reads it unwritten: the emulator's 0xff poison, not block 0's.
__global__ void read_unwritten(int* out) {
  __shared__ int s_value;
  if (blockIdx.x == 0) s_value = 7;
  __syncthreads();
  if (threadIdx.x == 0) out[blockIdx.x] = s_value;
}

__global__ void divergent_barrier() {
  if (threadIdx.x % 2 == 0) {
    __syncthreads();
  } else {
    __syncthreads();
  }
}

__global__ void shuffle_after_exit() {
  if (threadIdx.x == 5) return;
  __shfl_xor_sync(0xffffffffu, 1, 1);
}

__global__ void shuffle_everywhere() { __shfl_xor_sync(0xffffffffu, 1, 1); }

// Warp 0 shuffles and exits; thread 40 then waits at the barrier for the rest of warp 1, which waits in a
// shuffle for thread 40.
__global__ void deadlock() {
  if (threadIdx.x < 32) __shfl_xor_sync(0xffffffffu, 1, 1);
  if (threadIdx.x == 40) __syncthreads();
  if (threadIdx.x >= 32) __shfl_xor_sync(0xffffffffu, 1, 1);
}

}  // namespace

int main(int argc, char** argv) {
  const char* name = argc > 1 ? argv[1] : "";
  if (std::strcmp(name, "reduce") == 0) {
    int out[3] = {0, 0, 0};
    emulate_cooperative_launch(dim3(3), dim3(kThreads), 0, block_sum, out);
    std::printf("%d %d %d\n", out[0], out[1], out[2]);
  } else if (std::strcmp(name, "race") == 0) {
    int seen[2] = {-1, -1};
    for (int schedule = 0; schedule < 2; ++schedule) {
      emulation_set_schedule(schedule);
      emulate_cooperative_launch(dim3(1), dim3(kThreads), 0, racy_read, &seen[schedule]);
    }
    std::printf("%d %d\n", seen[0], seen[1]);
  } else if (std::strcmp(name, "poison") == 0) {
    int out[2] = {0, 0};
    emulate_cooperative_launch(dim3(2), dim3(kThreads), 0, read_unwritten, out);
    std::printf("%d %d\n", out[0], out[1]);
  } else if (std::strcmp(name, "divergent_barrier") == 0) {
    emulate_cooperative_launch(dim3(1), dim3(kThreads), 0, divergent_barrier);
  } else if (std::strcmp(name, "broken_warp") == 0) {
    emulate_cooperative_launch(dim3(1), dim3(48), 0, shuffle_everywhere);
  } else if (std::strcmp(name, "shuffle_after_exit") == 0) {
    emulate_cooperative_launch(dim3(1), dim3(kThreads), 0, shuffle_after_exit);
  } else if (std::strcmp(name, "deadlock") == 0) {
    emulate_cooperative_launch(dim3(1), dim3(kThreads), 0, deadlock);
  } else {
    return 2;
  }
  const std::string failure = emulation_take_failure();
  if (failure.empty()) return 0;
  std::fprintf(stderr, "%s\n", failure.c_str());
  return 1;
}
