// The primitives of every op's argument checks. Each message is the one igev_ext/_checks.py raises for
// the same condition, word for word (shapes as Python tuples, dtypes as torch.<name>), and raises the
// same Python type: TORCH_CHECK_TYPE is a TypeError, TORCH_CHECK_VALUE a ValueError. So a caller of
// torch.ops.igev_ext.<op> reads what the public op and the reference say (tests/test_input_checks.py).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <cstdint>
#include <limits>
#include <ostream>
#include <string>
#include <utility>

namespace igev_ext {

constexpr int64_t kInt64Max = std::numeric_limits<int64_t>::max();
// Taps -radius..radius sit at fp32 positions: beyond 2^24 neighbouring taps round to one position.
constexpr int64_t kMaxRadius = int64_t(1) << 24;

// Sizes as Python prints a tuple: "(1, 8, 3, 5)", "(5,)", "()".
struct PyShape {
  at::IntArrayRef sizes;
};

inline std::ostream& operator<<(std::ostream& out, const PyShape& shape) {
  out << '(';
  for (size_t i = 0; i < shape.sizes.size(); ++i) out << (i ? ", " : "") << shape.sizes[i];
  return out << (shape.sizes.size() == 1 ? ",)" : ")");
}

inline PyShape py(at::IntArrayRef sizes) { return {sizes}; }
inline PyShape py(const at::Tensor& tensor) { return {tensor.sizes()}; }

// A dtype as Python prints it: "torch.float32".
struct PyDtype {
  at::ScalarType type;
};

inline std::ostream& operator<<(std::ostream& out, const PyDtype& dtype) {
  switch (dtype.type) {
    case at::kByte: return out << "torch.uint8";
    case at::kChar: return out << "torch.int8";
    case at::kShort: return out << "torch.int16";
    case at::kInt: return out << "torch.int32";
    case at::kLong: return out << "torch.int64";
    case at::kHalf: return out << "torch.float16";
    case at::kFloat: return out << "torch.float32";
    case at::kDouble: return out << "torch.float64";
    case at::kComplexHalf: return out << "torch.complex32";
    case at::kComplexFloat: return out << "torch.complex64";
    case at::kComplexDouble: return out << "torch.complex128";
    case at::kBool: return out << "torch.bool";
    case at::kBFloat16: return out << "torch.bfloat16";
    case at::kFloat8_e5m2: return out << "torch.float8_e5m2";
    case at::kFloat8_e4m3fn: return out << "torch.float8_e4m3fn";
    case at::kFloat8_e5m2fnuz: return out << "torch.float8_e5m2fnuz";
    case at::kFloat8_e4m3fnuz: return out << "torch.float8_e4m3fnuz";
    default: return out << "torch." << c10::toString(dtype.type);
  }
}

inline PyDtype py(at::ScalarType type) { return {type}; }

// The dtypes the kernels are built for (float8 and complex are not).
inline bool is_kernel_float(at::ScalarType type) {
  return type == at::kHalf || type == at::kBFloat16 || type == at::kFloat || type == at::kDouble;
}

inline void check_float_dtype(const char* op, const std::string& name, const at::Tensor& tensor) {
  TORCH_CHECK_TYPE(is_kernel_float(tensor.scalar_type()), op, ": ", name,
                   " must be a floating-point tensor (float16, bfloat16, float32 or float64), got dtype ",
                   py(tensor.scalar_type()));
}

// value in [low, high]; `why` explains a data-dependent high.
inline int64_t check_int(const char* op, const std::string& name, int64_t value, int64_t low,
                         int64_t high = kInt64Max, const std::string& why = "") {
  if (value >= low && value <= high) return value;
  if (high == kInt64Max) {
    if (low == 1) TORCH_CHECK_VALUE(false, op, ": ", name, " must be a positive int", why, ", got ", value);
    TORCH_CHECK_VALUE(false, op, ": ", name, " must be an int >= ", low, why, ", got ", value);
  }
  TORCH_CHECK_VALUE(false, op, ": ", name, " must be an int in [", low, ", ", high, "]", why, ", got ", value);
  return value;
}

// An output of `sizes` and `itemsize`-byte elements must be addressable (its byte count in int64); `cause`
// names the argument that sized it.
inline void check_output_size(const char* op, at::IntArrayRef sizes, int64_t itemsize, const std::string& cause) {
  for (const int64_t size : sizes)
    if (size == 0) return;
  __int128 bytes = itemsize;  // every factor is below 2^63: the product of two stays below 2^126
  for (const int64_t size : sizes) {
    bytes *= size;
    TORCH_CHECK_VALUE(bytes <= kInt64Max, op, ": ", cause, " gives an output of shape ", py(sizes),
                      ", more than 2**63 - 1 bytes");
  }
}

// A pyramid level count: each level halves the `bins` of `source` (floor, as avg_pool does) and must keep
// at least one, so 1 <= levels <= bit_length(bins) where anything is sampled (pixels > 0); with nothing to
// sample, up to 63 (the kernels shift by the level).
inline int64_t check_levels(const char* op, const std::string& name, int64_t value, int64_t bins,
                            const std::string& source, int64_t pixels) {
  check_int(op, name, value, 1);
  if (value <= 63 && (pixels == 0 || (bins >> (value - 1)) >= 1)) return value;
  if (pixels == 0) return check_int(op, name, value, 1, 63);
  TORCH_CHECK_VALUE(bins > 0, op, ": ", source, " has no bins to look up in (", name, " = ", value, ")");
  int64_t bit_length = 0;
  for (int64_t b = bins; b > 0; b >>= 1) ++bit_length;
  return check_int(op, name, value, 1, bit_length,
                   " (" + source + " has " + std::to_string(bins) + " bins; each level halves them and needs at "
                   "least one)");
}

inline int64_t check_radius(const char* op, int64_t radius) { return check_int(op, "radius", radius, 0, kMaxRadius); }

// left / right: floating-point [B, C, H, W] tensors of one dtype and device and one shape, or with
// right_width_free (an all-pairs correlation's [B, C, H, W2] right) one B, C and H; igev_ext/_checks.py's
// check_feature_pair, in its order and words.
inline void check_feature_pair(const char* op, const at::Tensor& left, const at::Tensor& right,
                               bool right_width_free = false) {
  for (const auto& [name, tensor] : {std::pair<const char*, const at::Tensor&>{"left", left}, {"right", right}}) {
    TORCH_CHECK_VALUE(tensor.dim() == 4, op, ": ", name, " must be [B, C, H, W], got shape ", py(tensor));
    check_float_dtype(op, name, tensor);
  }
  if (right_width_free) {
    TORCH_CHECK_VALUE(left.size(0) == right.size(0) && left.size(1) == right.size(1) && left.size(2) == right.size(2),
                      op, ": left ", py(left), " and right ", py(right), " must agree in B, C, H");
  } else {
    TORCH_CHECK_VALUE(left.sizes() == right.sizes(), op, ": left and right must have the same shape, got ", py(left),
                      " and ", py(right));
  }
  TORCH_CHECK_TYPE(left.scalar_type() == right.scalar_type(), op, ": left and right must have the same dtype, got ",
                   py(left.scalar_type()), " and ", py(right.scalar_type()));
  TORCH_CHECK_VALUE(left.device() == right.device(), op, ": left and right must be on the same device, got ",
                    left.device(), " and ", right.device());
}

}  // namespace igev_ext
