// Correlation lookup with the all-pairs correlation computed on the fly from the features, on CUDA
// (docs/ops.md §4): its device code, then its host entries. The device code (everything above
// IGEV_EXT_DEVICE_CODE_ONLY) has no ATen in it, so tests/test_cuda_kernels_emulated.py also runs it on the CPU
// (tests/cuda_emulation includes this file with IGEV_EXT_DEVICE_CODE_ONLY defined).
//
// corr_l[b,h,w,j] = sum_c L[b,c,h,w] * R_l[b,c,h,j],
// R_l the right features average-pooled l times along width (linearity: pooling
// the correlation), sampled at (w - disp) / 2^l + t. Only the 2r + 2 bins a
// pixel's taps touch are correlated; nothing O(H * W * W2) is stored.
//
// Backward, by gathers only (deterministic, no atomics on values):
// dL[c, w] = sum over the pixel's touched bins of coefficient * R_l[c, j];
// dR: right bin j of level l receives from every pixel of its row whose window
// [first, first + 2r + 1] covers j. A block per image row sorts the row's pixels
// by window start (a stable counting sort in shared memory), so each dR element
// reads its contributors as a few contiguous runs, in pixel order.
#include <cstddef>
#include <cstdint>

#include "dynamic_shared.cuh"
#include "grid_stride.cuh"
#include "linear_sampling.cuh"

namespace igev_ext {
namespace {

constexpr int kRightThreads = 256;
constexpr int64_t kRightChannels = 32;  // channels of dR per block; the row's sort is redone per chunk

struct FeatureStrides {
  int64_t b, c, h, w;
};

struct FeatureShape {
  int64_t B, C, H, W, W2;
};

// The window of pixel (w, disp) at level l: position (w - disp) / 2^l - r of tap -r.
template <typename acc_t>
__device__ __forceinline__ TapWindow<acc_t> corr_window(int64_t w, acc_t disp, int64_t level, int64_t radius) {
  return tap_window((static_cast<acc_t>(w) - disp) / static_cast<acc_t>(int64_t(1) << level) -
                    static_cast<acc_t>(radius));
}

// corr_l[w][j] of pixel (b, h, w): its left feature against right pyramid bin j (zero outside it).
template <typename scalar_t, typename acc_t>
__device__ __forceinline__ acc_t correlation_bin(const scalar_t* __restrict__ left_pixel,
                                                 const scalar_t* __restrict__ right_row, FeatureStrides sl,
                                                 FeatureStrides sr, int64_t C, int64_t W2, int64_t level, int64_t j) {
  if (j < 0 || j >= (W2 >> level)) return acc_t(0);
  const int64_t size = int64_t(1) << level;
  acc_t sum = acc_t(0);
  for (int64_t c = 0; c < C; ++c) {
    acc_t right = acc_t(0);
    for (int64_t m = 0; m < size; ++m) right += static_cast<acc_t>(right_row[c * sr.c + (j * size + m) * sr.w]);
    sum += static_cast<acc_t>(left_pixel[c * sl.c]) * right;
  }
  return sum / static_cast<acc_t>(size);
}

// Mean of right[b, c, h, 2^l j .. 2^l (j + 1) - 1] (the caller keeps j inside the level).
template <typename scalar_t, typename acc_t>
__device__ __forceinline__ acc_t pooled_right(const scalar_t* __restrict__ right_channel, int64_t stride_w,
                                              int64_t level, int64_t j) {
  const int64_t size = int64_t(1) << level;
  acc_t sum = acc_t(0);
  for (int64_t m = 0; m < size; ++m) sum += static_cast<acc_t>(right_channel[(j * size + m) * stride_w]);
  return sum / static_cast<acc_t>(size);
}

template <typename scalar_t, typename acc_t>
__global__ void feature_corr_lookup_forward_cuda_kernel(const scalar_t* __restrict__ left,
                                                        const scalar_t* __restrict__ right, FeatureStrides sl,
                                                        FeatureStrides sr, FeatureShape n,
                                                        const acc_t* __restrict__ disp, int64_t levels,
                                                        int64_t radius, acc_t* __restrict__ out) {
  const int64_t HW = n.H * n.W, T = taps(radius);
  IGEV_EXT_GRID_STRIDE_LOOP(index, n.B * HW) {  // index decodes to (b, h, w)
    const int64_t p = index % HW, b = index / HW, h = p / n.W, w = p % n.W;
    const scalar_t* left_pixel = left + b * sl.b + h * sl.h + w * sl.w;
    const scalar_t* right_row = right + b * sr.b + h * sr.h;
    for (int64_t l = 0; l < levels; ++l) {
      acc_t* y = out + (b * levels + l) * T * HW + p;
      const auto window = corr_window(w, disp[index], l, radius);
      if (!window.valid) {
        const acc_t value = invalid_tap_value(disp[index]);
        for (int64_t k = 0; k < T; ++k) y[k * HW] = value;
        continue;
      }
      acc_t low = correlation_bin<scalar_t, acc_t>(left_pixel, right_row, sl, sr, n.C, n.W2, l, window.first);
      for (int64_t k = 0; k < T; ++k) {
        const acc_t high =
            correlation_bin<scalar_t, acc_t>(left_pixel, right_row, sl, sr, n.C, n.W2, l, window.first + k + 1);
        y[k * HW] = (acc_t(1) - window.a) * low + window.a * high;
        low = high;
      }
    }
  }
}

// grad_left[b, c, h, w] (contiguous, w fastest) = sum_{l, k} bin_gradient(k) * R_l[c, first + k].
template <typename scalar_t, typename acc_t>
__global__ void feature_corr_lookup_backward_left_cuda_kernel(const acc_t* __restrict__ grad,
                                                              const scalar_t* __restrict__ right, FeatureStrides sr,
                                                              FeatureShape n, const acc_t* __restrict__ disp,
                                                              int64_t levels, int64_t radius,
                                                              scalar_t* __restrict__ grad_left) {
  const int64_t HW = n.H * n.W, T = taps(radius);
  const int64_t p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;  // blockIdx.y decodes to c, blockIdx.z to b
  if (p >= HW) return;
  IGEV_EXT_GRID_Z_LOOP(b, n.B) IGEV_EXT_GRID_Y_LOOP(c, n.C) {
    const scalar_t* right_channel = right + b * sr.b + c * sr.c + (p / n.W) * sr.h;
    acc_t sum = acc_t(0);
    for (int64_t l = 0; l < levels; ++l) {
      const auto window = corr_window(p % n.W, disp[b * HW + p], l, radius);
      if (!window.valid) continue;
      const acc_t* g = grad + (b * levels + l) * T * HW + p;
      for (int64_t k = 0; k <= T; ++k) {
        const int64_t j = window.first + k;
        if (j < 0 || j >= (n.W2 >> l)) continue;
        sum += bin_gradient(window.a, k, T, [&](int64_t t) { return g[t * HW]; }) *
               pooled_right<scalar_t, acc_t>(right_channel, sr.w, l, j);
      }
    }
    grad_left[(b * n.C + c) * HW + p] = static_cast<scalar_t>(sum);
  }
}

// Shared memory of one row's sort, per level l (runs of the level: W, W, W and bins_l + T + 1):
// frac[w] the pixel's fractional weight; key[w] = first + T, the bucket of its window start
// (-1: its window misses every bin); member[] the pixels ordered by (key, w); end[key] one past
// the key's last member (bucket key spans [end[key - 1], end[key]), end[-1] = 0).
template <typename acc_t>
struct RowSort {
  acc_t* frac;
  int* key;
  int* member;
  int* end;
  int64_t W, T;

  __device__ RowSort(unsigned char* smem, int64_t levels, int64_t W_, int64_t W2, int64_t T_, int64_t l)
      : W(W_), T(T_) {
    frac = reinterpret_cast<acc_t*>(smem) + l * W_;
    int* ints = reinterpret_cast<int*>(reinterpret_cast<acc_t*>(smem) + levels * W_);
    key = ints + l * W_;
    member = ints + levels * W_ + l * W_;
    int* ends = ints + 2 * levels * W_;
    for (int64_t m = 0; m < l; ++m) ends += (W2 >> m) + T_ + 1;
    end = ends;
  }

  __device__ int begin_of(int64_t k) const { return k == 0 ? 0 : end[k - 1]; }
};

template <typename acc_t>
inline size_t row_sort_bytes(int64_t levels, int64_t W, int64_t W2, int64_t T) {
  size_t ints = 2 * levels * W;
  for (int64_t l = 0; l < levels; ++l) ints += (W2 >> l) + T + 1;
  return levels * W * sizeof(acc_t) + ints * sizeof(int);
}

// Builds every level's RowSort of row (b, h): keys in parallel, then one warp per level counts,
// scans and places the pixels in w order (ranks within a 32-pixel chunk by __match_any_sync).
template <typename acc_t>
__device__ void sort_row(unsigned char* smem, const acc_t* __restrict__ disp_row, int64_t levels, int64_t radius,
                         int64_t W, int64_t W2) {
  const int64_t T = taps(radius);
  for (int64_t item = threadIdx.x; item < levels * W; item += blockDim.x) {
    const int64_t l = item / W, w = item % W;
    RowSort<acc_t> sort(smem, levels, W, W2, T, l);
    const auto window = corr_window(w, disp_row[w], l, radius);
    const int64_t key = window.first + T;  // window [first, first + T] meets [0, bins) iff 0 <= key < bins + T
    const bool used = window.valid && key >= 0 && key < (W2 >> l) + T;
    sort.frac[w] = window.a;
    sort.key[w] = used ? static_cast<int>(key) : -1;
  }
  __syncthreads();
  const int lane = threadIdx.x % 32, warp = threadIdx.x / 32, warps = blockDim.x / 32;
  for (int64_t l = warp; l < levels; l += warps) {
    RowSort<acc_t> sort(smem, levels, W, W2, T, l);
    const int64_t keys = (W2 >> l) + T;
    for (int64_t k = lane; k <= keys; k += 32) sort.end[k] = 0;
    __syncwarp();
    for (int64_t w = lane; w < W; w += 32)
      if (sort.key[w] >= 0) atomicAdd(&sort.end[sort.key[w]], 1);  // integer counts: order-independent
    __syncwarp();
    int carry = 0;  // exclusive scan: end[k] becomes the start of bucket k
    for (int64_t base = 0; base < keys; base += 32) {
      const int64_t k = base + lane;
      const int count = k < keys ? sort.end[k] : 0;
      int inclusive = count;
      for (int offset = 1; offset < 32; offset *= 2) {
        const int up = __shfl_up_sync(0xffffffffu, inclusive, offset);
        if (lane >= offset) inclusive += up;
      }
      if (k < keys) sort.end[k] = carry + inclusive - count;
      carry += __shfl_sync(0xffffffffu, inclusive, 31);
    }
    __syncwarp();
    for (int64_t base = 0; base < W; base += 32) {  // stable placement: start[k] advances to the end of bucket k
      const int64_t w = base + lane;
      const int key = w < W ? sort.key[w] : -1;
      const unsigned peers = __match_any_sync(0xffffffffu, key);
      const int rank = __popc(peers & ((1u << lane) - 1u));
      if (key >= 0) sort.member[sort.end[key] + rank] = static_cast<int>(w);
      __syncwarp();
      if (key >= 0 && rank == 0) sort.end[key] += __popc(peers);
      __syncwarp();
    }
  }
  __syncthreads();
}

// grad_right[b, c, h, v] = sum_l (1 / 2^l) sum over pixels w whose level-l window covers j = v >> l of
// bin_gradient(j - first_w) * L[b, c, h, w]; the contributors are buckets j - T .. j + 0 of window starts.
template <typename scalar_t, typename acc_t>
__global__ void __launch_bounds__(kRightThreads)
    feature_corr_lookup_backward_right_cuda_kernel(const acc_t* __restrict__ grad, const scalar_t* __restrict__ left,
                                                   FeatureStrides sl, FeatureShape n, const acc_t* __restrict__ disp,
                                                   int64_t levels, int64_t radius, scalar_t* __restrict__ grad_right) {
  unsigned char* smem = dynamic_shared_memory();
  const int64_t HW = n.H * n.W, T = taps(radius);
  const int64_t row = blockIdx.x, b = row / n.H, h = row % n.H;  // blockIdx.x decodes to (b, h)
  const int64_t c0 = int64_t(blockIdx.y) * kRightChannels, channels = min(kRightChannels, n.C - c0);
  sort_row<acc_t>(smem, disp + row * n.W, levels, radius, n.W, n.W2);
  for (int64_t item = threadIdx.x; item < channels * n.W2; item += blockDim.x) {
    const int64_t c = c0 + item / n.W2, v = item % n.W2;  // v fastest: neighbouring threads, neighbouring buckets
    const scalar_t* left_channel = left + b * sl.b + c * sl.c + h * sl.h;
    acc_t sum = acc_t(0);
    for (int64_t l = 0; l < levels; ++l) {
      const int64_t j = v >> l;
      if (j >= (n.W2 >> l)) continue;
      RowSort<acc_t> sort(smem, levels, n.W, n.W2, T, l);
      const acc_t* g = grad + (b * levels + l) * T * HW + h * n.W;  // tap t of pixel w at g[t * HW + w]
      acc_t level_sum = acc_t(0);
      for (int64_t key = j; key <= j + T; ++key) {  // window start first = key - T, bin j is its tap k = j - first
        const int64_t k = j - key + T;
        for (int e = sort.begin_of(key); e < sort.end[key]; ++e) {
          const int64_t w = sort.member[e];
          level_sum += bin_gradient(sort.frac[w], k, T, [&](int64_t t) { return g[t * HW + w]; }) *
                       static_cast<acc_t>(left_channel[w * sl.w]);
        }
      }
      sum += level_sum / static_cast<acc_t>(int64_t(1) << l);
    }
    grad_right[((b * n.C + c) * n.H + h) * n.W2 + v] = static_cast<scalar_t>(sum);
  }
}

// grad_disp[b, 0, h, w] = -sum_{l, t} g * (corr_l[first + t + 1] - corr_l[first + t]) / 2^l.
template <typename scalar_t, typename acc_t>
__global__ void feature_corr_lookup_disp_backward_cuda_kernel(const acc_t* __restrict__ grad,
                                                              const scalar_t* __restrict__ left,
                                                              const scalar_t* __restrict__ right, FeatureStrides sl,
                                                              FeatureStrides sr, FeatureShape n,
                                                              const acc_t* __restrict__ disp, int64_t levels,
                                                              int64_t radius, acc_t* __restrict__ grad_disp) {
  const int64_t HW = n.H * n.W, T = taps(radius);
  IGEV_EXT_GRID_STRIDE_LOOP(index, n.B * HW) {
    const int64_t p = index % HW, b = index / HW, h = p / n.W, w = p % n.W;
    const scalar_t* left_pixel = left + b * sl.b + h * sl.h + w * sl.w;
    const scalar_t* right_row = right + b * sr.b + h * sr.h;
    acc_t sum = acc_t(0);
    for (int64_t l = 0; l < levels; ++l) {
      const auto window = corr_window(w, disp[index], l, radius);
      if (!window.valid) continue;
      const acc_t size = static_cast<acc_t>(int64_t(1) << l);
      const acc_t* g = grad + (b * levels + l) * T * HW + p;
      acc_t low = correlation_bin<scalar_t, acc_t>(left_pixel, right_row, sl, sr, n.C, n.W2, l, window.first);
      for (int64_t k = 0; k < T; ++k) {
        const acc_t high =
            correlation_bin<scalar_t, acc_t>(left_pixel, right_row, sl, sr, n.C, n.W2, l, window.first + k + 1);
        sum -= g[k * HW] * (high - low) / size;
        low = high;
      }
    }
    grad_disp[index] = sum;
  }
}

// The dR kernel: a block of kRightThreads per image row (b, h) and chunk of kRightChannels channels.
inline dim3 feature_corr_right_grid(const FeatureShape& n) {
  return dim3(static_cast<unsigned int>(n.B * n.H),
              static_cast<unsigned int>((n.C + kRightChannels - 1) / kRightChannels));
}

}  // namespace
}  // namespace igev_ext

// The host entries, with ATen (left out where tests/cuda_emulation compiles the device code above).
#ifndef IGEV_EXT_DEVICE_CODE_ONLY
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "../feature_corr_lookup.h"
#include "dynamic_shared_opt_in.h"
#include "grid_stride.cuh"

namespace igev_ext {
namespace {

inline FeatureStrides feature_strides(const at::Tensor& t) {
  return {t.stride(0), t.stride(1), t.stride(2), t.stride(3)};
}

inline FeatureShape feature_shape(const at::Tensor& left, const at::Tensor& right) {
  return {left.size(0), left.size(1), left.size(2), left.size(3), right.size(3)};
}

at::Tensor feature_corr_lookup_forward_cuda(const at::Tensor& left, const at::Tensor& right, const at::Tensor& disp,
                                            int64_t levels, int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return lookup_forward_host(
      left, feature_corr_lookup_shape(left, levels, radius), disp, [&](const at::Tensor& x, at::Tensor& out) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(),
                                        "feature_corr_lookup_forward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          feature_corr_lookup_forward_cuda_kernel<scalar_t, acc_t>
              <<<element_blocks(x.numel()), kElementThreads, 0, stream>>>(
                  left.const_data_ptr<scalar_t>(), right.const_data_ptr<scalar_t>(), feature_strides(left),
                  feature_strides(right), feature_shape(left, right), x.const_data_ptr<acc_t>(), levels, radius,
                  out.mutable_data_ptr<acc_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

std::tuple<at::Tensor, at::Tensor> feature_corr_lookup_backward_cuda(const at::Tensor& grad, const at::Tensor& left,
                                                                     const at::Tensor& right, const at::Tensor& disp,
                                                                     int64_t levels, int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  check_lookup_grad("feature_corr_lookup_backward", grad, feature_corr_lookup_shape(left, levels, radius));
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return feature_corr_lookup_backward_host(
      grad, left, right, disp,
      [&](const at::Tensor& g, const at::Tensor& x, at::Tensor& grad_left, at::Tensor& grad_right) {
        const auto n = feature_shape(left, right);
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(),
                                        "feature_corr_lookup_backward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          feature_corr_lookup_backward_left_cuda_kernel<scalar_t, acc_t>
              <<<pixel_grid(n.H * n.W, n.C, n.B), kElementThreads, 0, stream>>>(
                  g.const_data_ptr<acc_t>(), right.const_data_ptr<scalar_t>(), feature_strides(right), n,
                  x.const_data_ptr<acc_t>(), levels, radius, grad_left.mutable_data_ptr<scalar_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
          const auto kernel = feature_corr_lookup_backward_right_cuda_kernel<scalar_t, acc_t>;
          const size_t bytes = row_sort_bytes<acc_t>(levels, n.W, n.W2, taps(radius));
          const int64_t device_limit = device_dynamic_shared_limit();
          TORCH_CHECK(static_cast<int64_t>(bytes) <= device_limit, "feature_corr_lookup_backward: a row of W = ", n.W,
                      ", W2 = ", n.W2, " at ", levels, " levels needs ", bytes,
                      " bytes of shared memory, the device has ", device_limit,
                      "; use the stored correlation (corr_lookup) for rows this wide");
          opt_in_dynamic_shared(kernel, static_cast<int64_t>(bytes));
          kernel<<<feature_corr_right_grid(n), kRightThreads, bytes, stream>>>(
              g.const_data_ptr<acc_t>(), left.const_data_ptr<scalar_t>(), feature_strides(left), n,
              x.const_data_ptr<acc_t>(), levels, radius, grad_right.mutable_data_ptr<scalar_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

at::Tensor feature_corr_lookup_disp_backward_cuda(const at::Tensor& grad, const at::Tensor& left,
                                                  const at::Tensor& right, const at::Tensor& disp, int64_t levels,
                                                  int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return lookup_disp_backward_host(
      left, grad, disp, [&](const at::Tensor& g, const at::Tensor& x, at::Tensor& grad_disp) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(),
                                        "feature_corr_lookup_disp_backward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          feature_corr_lookup_disp_backward_cuda_kernel<scalar_t, acc_t>
              <<<element_blocks(x.numel()), kElementThreads, 0, stream>>>(
                  g.const_data_ptr<acc_t>(), left.const_data_ptr<scalar_t>(), right.const_data_ptr<scalar_t>(),
                  feature_strides(left), feature_strides(right), feature_shape(left, right), x.const_data_ptr<acc_t>(),
                  levels, radius, grad_disp.mutable_data_ptr<acc_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("feature_corr_lookup", &feature_corr_lookup_forward_cuda);
  m.impl("feature_corr_lookup_backward", &feature_corr_lookup_backward_cuda);
  m.impl("feature_corr_lookup_disp_backward", &feature_corr_lookup_disp_backward_cuda);
}

}  // namespace igev_ext

#endif  // IGEV_EXT_DEVICE_CODE_ONLY
