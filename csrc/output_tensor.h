// Allocation of op outputs. With IGEV_EXT_POISON_OUTPUTS=1 in the environment
// (read once, at the first allocation) every output is filled with NaN before
// its kernel runs, so tests see any element a kernel failed to write.
#pragma once

#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>

#include <cstdlib>
#include <cstring>
#include <limits>

namespace igev_ext {

inline bool poison_outputs() {
  static const bool enabled = [] {
    const char* value = std::getenv("IGEV_EXT_POISON_OUTPUTS");
    return value != nullptr && std::strcmp(value, "1") == 0;
  }();
  return enabled;
}

inline at::Tensor empty_output(at::IntArrayRef sizes, const at::TensorOptions& options) {
  auto out = at::empty(sizes, options.memory_format(at::MemoryFormat::Contiguous));
  if (poison_outputs() && out.numel() > 0) out.fill_(std::numeric_limits<double>::quiet_NaN());
  return out;
}

}  // namespace igev_ext
