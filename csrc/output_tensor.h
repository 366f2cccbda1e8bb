// Allocation of op outputs. With IGEV_EXT_POISON_OUTPUTS=1 in the environment
// (read once, at the first allocation) every output is filled with NaN before
// its kernel runs, so tests see any element a kernel failed to write.
// Large CPU outputs ask Linux for transparent huge pages (madvise): a first touch
// then faults once per 2 MiB instead of once per 4 KiB page, which on a VM costs
// as much as writing the output (a fresh 46 MB volume gradient: ~20 -> ~4 ms).
#pragma once

#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace igev_ext {

inline bool poison_outputs() {
  static const bool enabled = [] {
    const char* value = std::getenv("IGEV_EXT_POISON_OUTPUTS");
    return value != nullptr && std::strcmp(value, "1") == 0;
  }();
  return enabled;
}

// Huge pages for the 2 MiB-aligned interior of a fresh CPU buffer (none beyond it: no memory is added);
// advice only, so a kernel without transparent huge pages or a failed call changes nothing.
inline void advise_huge_pages(const at::Tensor& t) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  constexpr uintptr_t kHugePage = uintptr_t(1) << 21;
  if (!t.is_cpu() || t.nbytes() < 2 * kHugePage) return;
  const auto address = reinterpret_cast<uintptr_t>(t.data_ptr());
  const uintptr_t begin = (address + kHugePage - 1) & ~(kHugePage - 1), end = (address + t.nbytes()) & ~(kHugePage - 1);
  if (end > begin) madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
#else
  (void)t;
#endif
}

inline at::Tensor empty_output(at::IntArrayRef sizes, const at::TensorOptions& options) {
  auto out = at::empty(sizes, options.memory_format(at::MemoryFormat::Contiguous));
  advise_huge_pages(out);
  if (poison_outputs() && out.numel() > 0) out.fill_(std::numeric_limits<double>::quiet_NaN());
  return out;
}

}  // namespace igev_ext
