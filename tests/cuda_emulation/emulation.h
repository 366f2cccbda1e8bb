// Runs CUDA kernels on the CPU: the CUDA keywords become plain C++, and a launch runs every thread of
// every block with blockIdx / threadIdx set, one block after another.
// - emulate_launch: a block's threads one after another, for kernels whose threads never see one another
//   (no shared memory, barriers or warp shuffles).
// - emulate_cooperative_launch: each thread of a block is a coroutine (ucontext) that runs until it
//   reaches __syncthreads or a warp shuffle, where it waits for the others, as on the GPU. __shared__
//   variables are function statics, one copy for the block's threads, kept in their own section
//   (emu_shared); it and the dynamic shared memory (dynamic_shared_memory(), the launch's
//   `shared_bytes`) are filled with 0xff bytes (NaN as floats, -1 as ints) before each block, so a read
//   of what no thread of the block wrote shows.
//   A barrier reached at different source lines by threads of one block, a shuffle whose warp is not
//   whole, threads that can never proceed, or a grid the harness finds too large stop the launch: the
//   first message waits in emulation_take_failure(), and later launches do nothing until it is taken.
//   Threads switch only where they wait, so each runs a whole stretch between barriers at a time, in an
//   order set by emulation_set_schedule: 0 thread order, 1 reverse, s > 1 an order shuffled afresh at
//   every round (seed s). Where two threads of a block race (one writes shared memory that another reads
//   or writes between the same barriers) the result depends on that order: running under several
//   schedules and comparing bitwise is the emulation's race check.
#pragma once

#include <ucontext.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <algorithm>
#include <cstring>
#include <functional>
#include <string>
#include <vector>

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
#define __launch_bounds__(...)
#define __shared__ static __attribute__((section("emu_shared")))
#define __align__(bytes) __attribute__((aligned(bytes)))

inline int64_t min(int64_t a, int64_t b) { return a < b ? a : b; }

struct uint2 {
  unsigned int x, y;
};
struct alignas(16) uint4 {
  unsigned int x, y, z, w;
};
inline uint4 make_uint4(unsigned int x, unsigned int y, unsigned int z, unsigned int w) { return {x, y, z, w}; }

template <typename Kernel, typename... Args>
void emulate_launch(dim3 grid, unsigned int threads, Kernel kernel, Args... args) {
  gridDim = grid, blockDim = dim3(threads);
  for (unsigned int z = 0; z < grid.z; ++z)
    for (unsigned int y = 0; y < grid.y; ++y)
      for (unsigned int x = 0; x < grid.x; ++x)
        for (unsigned int t = 0; t < threads; ++t) {
          blockIdx = dim3(x, y, z), threadIdx = dim3(t, 0, 0);
          kernel(args...);
        }
}

// The bounds of the emu_shared section, defined by the linker where a __shared__ variable exists.
extern "C" char __start_emu_shared[] __attribute__((weak));
extern "C" char __stop_emu_shared[] __attribute__((weak));

namespace emulation {

inline std::string failure;  // the first failure not yet taken

// A barrier over some threads: `arrived` of `members` are waiting at `line`; `generation` counts releases.
struct Barrier {
  int arrived = 0, line = 0;
  uint64_t generation = 0;
};

struct Thread {
  ucontext_t context;
  std::vector<char> stack;
  bool done = false;
  const uint64_t* waiting_on = nullptr;  // a barrier's generation, while waiting there
  uint64_t waiting_for = 0;              // ... until it differs from this
};

constexpr int kWarp = 32;

struct Block {
  std::vector<Thread> threads;
  ucontext_t scheduler;
  int current = 0, live = 0;
  bool in_thread = false, failed = false;
  Barrier block_barrier;
  std::vector<Barrier> warp_barriers;
  std::vector<uint64_t> lanes;  // a shuffle's values, a slot per thread
  std::vector<unsigned char> dynamic_shared;
  std::function<void()> body;
};

inline Block* block = nullptr;
inline int schedule = 0;

// Records the first failure. Called by a block's thread, it abandons the launch: the thread never resumes
// and the scheduler returns.
inline void fail(const char* what, int line) {
  if (failure.empty()) {
    char text[256];
    std::snprintf(text, sizeof(text), "cuda emulation: %s (line %d, block %u %u %u, thread %u %u %u)", what, line,
                  blockIdx.x, blockIdx.y, blockIdx.z, threadIdx.x, threadIdx.y, threadIdx.z);
    failure = text;
  }
  if (block != nullptr) {
    block->failed = true;
    if (block->in_thread) setcontext(&block->scheduler);
  }
}

inline void yield() {
  Thread& t = block->threads[block->current];
  swapcontext(&t.context, &block->scheduler);
}

inline void wait(Barrier& barrier, int members, int line) {
  if (barrier.arrived == 0) barrier.line = line;
  else if (barrier.line != line) fail("barrier reached at different lines by threads of one group", line);
  const uint64_t generation = barrier.generation;
  if (++barrier.arrived == members) {
    barrier.arrived = 0;
    ++barrier.generation;
    yield();  // the releasing thread, too, goes on in its turn of the schedule
    return;
  }
  Thread& t = block->threads[block->current];
  t.waiting_on = &barrier.generation, t.waiting_for = generation;
  while (barrier.generation == generation) yield();
  t.waiting_on = nullptr;
}

inline void syncthreads(int line) { wait(block->block_barrier, block->live, line); }

// Waits for the 32 lanes of this thread's warp (all of them: every warp-synchronous call here takes the
// full mask).
inline void syncwarp(int line) {
  const int warp = block->current / kWarp;
  if (static_cast<int>(block->threads.size()) < (warp + 1) * kWarp)
    fail("warp shuffle in a warp that is not whole", line);
  for (int lane = 0; lane < kWarp; ++lane)
    if (block->threads[warp * kWarp + lane].done) fail("warp shuffle after a lane of the warp exited", line);
  wait(block->warp_barriers[warp], kWarp, line);
}

// Publishes this lane's value to its warp, then gives `read` the warp's 32 slots (uint64_t, bytes of T).
template <typename T, typename Read>
auto exchange(T value, int line, Read read) {
  static_assert(sizeof(T) <= sizeof(uint64_t), "shuffles of up to 8 bytes");
  const int tid = block->current, warp = tid / kWarp;
  block->lanes[tid] = 0;
  std::memcpy(&block->lanes[tid], &value, sizeof(T));
  syncwarp(line);
  const auto result = read(&block->lanes[warp * kWarp]);
  syncwarp(line);  // every lane has read before the slots are reused
  return result;
}

// The value lane `source` of this thread's warp passed, or this thread's own when `source` is outside it.
template <typename T>
T shuffle(T value, int source, int line) {
  return exchange(value, line, [&](const uint64_t* slots) {
    T result = value;
    if (source >= 0 && source < kWarp) std::memcpy(&result, &slots[source], sizeof(T));
    return result;
  });
}

// The lanes of this thread's warp that passed the same value.
template <typename T>
unsigned match_any(T value, int line) {
  const int me = static_cast<int>(block->current % kWarp);
  return exchange(value, line, [&](const uint64_t* slots) {
    unsigned peers = 0;
    for (int lane = 0; lane < kWarp; ++lane)
      if (slots[lane] == slots[me]) peers |= 1u << lane;
    return peers;
  });
}

inline int lane() { return static_cast<int>(block->current % kWarp); }

// Threads run one at a time: an atomic is a plain read-modify-write.
inline int atomic_add(int* address, int value) {
  const int old = *address;
  *address += value;
  return old;
}

// A new order for the next round under a shuffled schedule (schedule > 1): Fisher-Yates on a 64-bit LCG.
inline void shuffle_order(std::vector<int>& order, uint64_t& random) {
  if (schedule <= 1) return;
  for (size_t i = order.size(); i > 1; --i) {
    random = random * 6364136223846793005ull + 1442695040888963407ull;
    std::swap(order[i - 1], order[(random >> 33) % i]);
  }
}

inline void set_thread_index(int tid) {
  threadIdx = dim3(tid % blockDim.x, (tid / blockDim.x) % blockDim.y, tid / (blockDim.x * blockDim.y));
}

inline void thread_entry() {
  block->body();
  Thread& t = block->threads[block->current];
  t.done = true;
  --block->live;
  // Threads that exited no longer hold up a barrier (as on the GPU).
  Barrier& barrier = block->block_barrier;
  if (barrier.arrived > 0 && barrier.arrived == block->live) barrier.arrived = 0, ++barrier.generation;
}

}  // namespace emulation

#define __syncthreads() emulation::syncthreads(__LINE__)
#define __syncwarp() emulation::syncwarp(__LINE__)
#define __match_any_sync(mask, value) emulation::match_any(value, __LINE__)
#define __shfl_sync(mask, value, source) emulation::shuffle(value, (source) & 31, __LINE__)
#define __shfl_xor_sync(mask, value, lane_mask) emulation::shuffle(value, emulation::lane() ^ (lane_mask), __LINE__)
#define __shfl_down_sync(mask, value, delta) \
  emulation::shuffle(value, emulation::lane() + static_cast<int>(delta), __LINE__)
#define __shfl_up_sync(mask, value, delta) \
  emulation::shuffle(value, emulation::lane() - static_cast<int>(delta), __LINE__)

inline int atomicAdd(int* address, int value) { return emulation::atomic_add(address, value); }
inline int __popc(unsigned int bits) { return __builtin_popcount(bits); }

namespace igev_ext {
namespace {
inline unsigned char* dynamic_shared_memory() { return emulation::block->dynamic_shared.data(); }
}  // namespace
}  // namespace igev_ext

extern "C" __attribute__((used)) inline void emulation_set_schedule(int schedule) { emulation::schedule = schedule; }

// The first failure since the last call ("" if none); clears it.
extern "C" __attribute__((used)) inline const char* emulation_take_failure() {
  static std::string taken;
  taken.swap(emulation::failure);
  emulation::failure.clear();
  return taken.c_str();
}

// kernel<<<grid, threads, shared_bytes>>>(args...)
template <typename Kernel, typename... Args>
void emulate_cooperative_launch(dim3 grid, dim3 threads, size_t shared_bytes, Kernel kernel, Args... args) {
  using namespace emulation;
  if (!failure.empty()) return;
  constexpr size_t kStack = 128 * 1024;
  const int count = static_cast<int>(threads.x * threads.y * threads.z);
  Block b;
  b.threads.resize(count);
  for (auto& t : b.threads) t.stack.resize(kStack);
  b.warp_barriers.resize((count + kWarp - 1) / kWarp);
  b.lanes.resize(count);
  b.dynamic_shared.resize(shared_bytes);  // operator new: 16-byte aligned, as the kernels' declaration
  b.body = [&] { kernel(args...); };
  block = &b;
  std::vector<int> order(count);
  for (int tid = 0; tid < count; ++tid) order[tid] = schedule == 1 ? count - 1 - tid : tid;
  uint64_t random = static_cast<uint64_t>(schedule);
  gridDim = grid, blockDim = threads;
  for (unsigned int z = 0; z < grid.z; ++z)
    for (unsigned int y = 0; y < grid.y; ++y)
      for (unsigned int x = 0; x < grid.x; ++x) {
        blockIdx = dim3(x, y, z);
        b.live = count;
        std::fill(b.dynamic_shared.begin(), b.dynamic_shared.end(), 0xff);
        if (__start_emu_shared != nullptr) std::memset(__start_emu_shared, 0xff, __stop_emu_shared - __start_emu_shared);
        b.block_barrier = Barrier{};
        for (auto& w : b.warp_barriers) w = Barrier{};
        for (auto& t : b.threads) {
          t.done = false, t.waiting_on = nullptr;
          getcontext(&t.context);
          t.context.uc_stack.ss_sp = t.stack.data();
          t.context.uc_stack.ss_size = t.stack.size();
          t.context.uc_link = &b.scheduler;
          makecontext(&t.context, thread_entry, 0);
        }
        // Rounds over the threads that can run, in the schedule's order: a waiting thread resumes once its
        // barrier has released.
        while (b.live > 0 && !b.failed) {
          bool ran = false;
          shuffle_order(order, random);
          for (const int tid : order) {
            Thread& t = b.threads[tid];
            if (t.done || (t.waiting_on != nullptr && *t.waiting_on == t.waiting_for)) continue;
            b.current = tid;
            set_thread_index(tid);
            b.in_thread = true;
            swapcontext(&b.scheduler, &t.context);
            b.in_thread = false;
            ran = true;
            if (b.failed) break;
          }
          if (!ran) fail("deadlock: every live thread waits at a barrier that cannot release", 0);
        }
        if (b.failed) {
          block = nullptr;
          return;
        }
      }
  block = nullptr;
}
