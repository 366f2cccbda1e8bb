// bfloat16 for the emulated kernels' 2-byte paths: the bits of torch.bfloat16, converted from float by
// rounding to nearest even, as c10::BFloat16 (NaN stays NaN).
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>

struct BFloat16 {
  uint16_t bits;
  BFloat16() = default;
  BFloat16(float value) {  // NOLINT: implicit, as c10::BFloat16
    uint32_t u;
    std::memcpy(&u, &value, sizeof(u));
    bits = std::isnan(value) ? uint16_t(0x7fc0) : static_cast<uint16_t>((u + 0x7fffu + ((u >> 16) & 1u)) >> 16);
  }
  operator float() const {
    const uint32_t u = static_cast<uint32_t>(bits) << 16;
    float value;
    std::memcpy(&value, &u, sizeof(value));
    return value;
  }
};
static_assert(sizeof(BFloat16) == 2, "the layout of torch.bfloat16");
