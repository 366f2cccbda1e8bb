// Geometry lookups of the GRU iterations on CUDA (SPEC.md §4).
//
// geo_volume_lookup: each volume [B, C, D, H, W] is read in place (any layout and
// float dtype, no permuted or fp32 copy, no stored pyramid); pixel (b, h, w) samples
// its own disparity line V[b, c, :, h, w] at disp * scale / 2^l + t.
// corr_lookup: the stored all-pairs correlation [B, H, W, W2], line corr[b, h, w, :]
// sampled at w / 2^l - disp / 2^l + t.
// Forward: a thread per (pixel, volume channel), which walks its own line, or per
// correlation output element, with w fastest, so tap writes coalesce and neighbouring
// pixels read neighbouring addresses of nearby bins. Backward: a thread per element (a
// chunk of bins for the volumes) of the source's gradient gathers the taps that touched
// it (each pixel owns its line: deterministic, no atomics, zeros written too, no memset).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <ATen/ops/zeros.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include <vector>

#include "../geometry_checks.h"
#include "../output_tensor.h"
#include "grid_stride.cuh"
#include "linear_sampling.cuh"

namespace igev_ext {
namespace {

struct VolumeStrides {
  int64_t b, c, d, h, w;
};

struct VolumeShape {
  int64_t B, C, D, H, W;
};

inline VolumeStrides volume_strides(const at::Tensor& v) {
  return {v.stride(0), v.stride(1), v.stride(2), v.stride(3), v.stride(4)};
}

inline VolumeShape volume_shape(const at::Tensor& v) { return {v.size(0), v.size(1), v.size(2), v.size(3), v.size(4)}; }

// out[b, (l*C + c)*T + k, h, w] = (1 - a) P_l[first + k] + a P_l[first + k + 1], P_l level l of V[b, c, :, h, w].
// A thread per (pixel, channel): blockIdx.y decodes to c, blockIdx.z to b. It walks its own line level by
// level, each bin read once for the two taps it weighs: T + 1 reads per level, not 2T (H100 runs 2 and 3,
// build + 22 iterations at the train point: this walk 5.0 ms, a thread per output element 10.6 ms).
template <typename scalar_t, typename acc_t>
__global__ void geo_volume_lookup_forward_cuda_kernel(const scalar_t* __restrict__ volume, VolumeStrides s,
                                                      VolumeShape n, const acc_t* __restrict__ disp, acc_t scale,
                                                      int64_t levels, int64_t radius, acc_t* __restrict__ out) {
  const int64_t HW = n.H * n.W, T = 2 * radius + 1;
  const int64_t p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  const int64_t pixel_offset = (p / n.W) * s.h + (p % n.W) * s.w;
  IGEV_EXT_GRID_Z_LOOP(b, n.B) {
    const acc_t x = disp[b * HW + p] * scale;
    IGEV_EXT_GRID_Y_LOOP(c, n.C) {
      const scalar_t* line = volume + b * s.b + c * s.c + pixel_offset;
      const auto read = [&](int64_t d) { return static_cast<acc_t>(line[d * s.d]); };
      for (int64_t l = 0; l < levels; ++l) {
        acc_t* taps = out + ((b * levels + l) * n.C + c) * T * HW + p;  // tap k at taps[k * HW]
        const acc_t position = x / static_cast<acc_t>(int64_t(1) << l) - static_cast<acc_t>(radius);
        const auto window = tap_window(position);
        if (!window.valid) {
          const acc_t value = invalid_tap_value(position);
          for (int64_t k = 0; k < T; ++k) taps[k * HW] = value;
          continue;
        }
        const int64_t bins = n.D >> l;
        acc_t low = pooled_bin<acc_t>(read, bins, l, window.first);
        for (int64_t k = 0; k < T; ++k) {
          const acc_t high = pooled_bin<acc_t>(read, bins, l, window.first + k + 1);
          taps[k * HW] = (acc_t(1) - window.a) * low + window.a * high;
          low = high;
        }
      }
    }
  }
}

constexpr int kBinChunk = 8;

__host__ __device__ inline int64_t bin_chunks(int64_t bins) { return (bins + kBinChunk - 1) / kBinChunk; }

// grad_volume[b, c, d, h, w] (contiguous) = sum_l (1 / 2^l) d(taps of level l) / d(bin d >> l).
// A thread per pixel and chunk of kBinChunk bins: blockIdx.y decodes to the chunk, blockIdx.z to (b, c); each
// level's window is found once per chunk, not once per bin, and the sums still run over l in order. kAccumulate:
// the sum is added to the fp32 (fp64) buffer grad_volume where a window touched the element (elsewhere it is an
// exact zero and the element is neither read nor written), so the iterations of a training step sum in place.
template <typename out_t, typename acc_t, bool kAccumulate>
__global__ void geo_volume_lookup_backward_cuda_kernel(const acc_t* __restrict__ grad, VolumeShape n,
                                                       const acc_t* __restrict__ disp, acc_t scale, int64_t levels,
                                                       int64_t radius, out_t* __restrict__ grad_volume) {
  const int64_t HW = n.H * n.W, T = 2 * radius + 1, chunks = bin_chunks(n.D);
  const int64_t p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  IGEV_EXT_GRID_Z_LOOP(bc, n.B * n.C) {
    const int64_t b = bc / n.C, c = bc % n.C;
    const acc_t x = disp[b * HW + p] * scale;
    IGEV_EXT_GRID_Y_LOOP(chunk, chunks) {
      const int64_t d0 = chunk * kBinChunk;
      acc_t sum[kBinChunk];
      bool touched[kBinChunk];
#pragma unroll
      for (int i = 0; i < kBinChunk; ++i) sum[i] = acc_t(0), touched[i] = false;
      for (int64_t l = 0; l < levels; ++l) {
        const acc_t size = static_cast<acc_t>(int64_t(1) << l);
        const auto window = tap_window(x / size - static_cast<acc_t>(radius));
        if (!window.valid) continue;
        const acc_t* g = grad + ((b * levels + l) * n.C + c) * T * HW + p;  // tap t at g[t * HW]
#pragma unroll
        for (int i = 0; i < kBinChunk; ++i) {
          const int64_t j = (d0 + i) >> l, k = j - window.first;
          if (d0 + i >= n.D || j >= (n.D >> l) || k < 0 || k > T) continue;  // (n.D >> l: the sample pooling drops)
          sum[i] += bin_gradient(window.a, k, T, [&](int64_t t) { return g[t * HW]; }) / size;
          touched[i] = true;
        }
      }
#pragma unroll
      for (int i = 0; i < kBinChunk; ++i) {
        if (d0 + i >= n.D) break;
        out_t* element = grad_volume + (bc * n.D + d0 + i) * HW + p;
        if constexpr (kAccumulate) {
          if (touched[i]) *element += sum[i];
        } else {
          *element = static_cast<out_t>(sum[i]);
        }
      }
    }
  }
}

// grad_disp[b, 0, h, w] += sum_{l, c, t} g * (P_l[first + t + 1] - P_l[first + t]) * scale / 2^l.
template <typename scalar_t, typename acc_t>
__global__ void geo_volume_lookup_disp_backward_cuda_kernel(const acc_t* __restrict__ grad,
                                                            const scalar_t* __restrict__ volume, VolumeStrides s,
                                                            VolumeShape n, const acc_t* __restrict__ disp, acc_t scale,
                                                            int64_t levels, int64_t radius,
                                                            acc_t* __restrict__ grad_disp) {
  const int64_t HW = n.H * n.W, T = 2 * radius + 1;
  IGEV_EXT_GRID_STRIDE_LOOP(index, n.B * HW) {  // index decodes to (b, h, w)
    const int64_t p = index % HW, b = index / HW;
    acc_t sum = acc_t(0);
    for (int64_t l = 0; l < levels; ++l) {
      const acc_t slope_scale = scale / static_cast<acc_t>(int64_t(1) << l);
      const auto window = tap_window(disp[index] * slope_scale - static_cast<acc_t>(radius));
      if (!window.valid) continue;
      const int64_t bins = n.D >> l;
      for (int64_t c = 0; c < n.C; ++c) {
        const scalar_t* line = volume + b * s.b + c * s.c + (p / n.W) * s.h + (p % n.W) * s.w;
        const auto read = [&](int64_t d) { return static_cast<acc_t>(line[d * s.d]); };
        const acc_t* g = grad + (b * levels * n.C + l * n.C + c) * T * HW + p;
        acc_t low = pooled_bin<acc_t>(read, bins, l, window.first);
        for (int64_t k = 0; k < T; ++k) {
          const acc_t high = pooled_bin<acc_t>(read, bins, l, window.first + k + 1);
          sum += g[k * HW] * (high - low) * slope_scale;
          low = high;
        }
      }
    }
    grad_disp[index] += sum;
  }
}

struct CorrShape {
  int64_t B, H, W, W2;
};

struct CorrStrides {
  int64_t b, h, w, v;
};

// out[b, l*T + k, h, w] = (1 - a) P_l[first + k] + a P_l[first + k + 1], P_l level l of corr[b, h, w, :],
// first + a the position (w - disp) / 2^l - r of tap -r. A thread per output element: blockIdx.y decodes
// to the output channel (l, k), blockIdx.z to b.
template <typename scalar_t, typename acc_t>
__global__ void corr_lookup_forward_cuda_kernel(const scalar_t* __restrict__ corr, CorrStrides s, CorrShape n,
                                                const acc_t* __restrict__ disp, int64_t levels, int64_t radius,
                                                acc_t* __restrict__ out) {
  const int64_t HW = n.H * n.W, T = 2 * radius + 1, channels = levels * T;
  const int64_t p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  const int64_t w = p % n.W, pixel_offset = (p / n.W) * s.h + w * s.w;
  IGEV_EXT_GRID_Z_LOOP(b, n.B) {
    const acc_t position = static_cast<acc_t>(w) - disp[b * HW + p];
    const scalar_t* line = corr + b * s.b + pixel_offset;
    const auto read = [&](int64_t v) { return static_cast<acc_t>(line[v * s.v]); };
    IGEV_EXT_GRID_Y_LOOP(channel, channels) {
      const int l = static_cast<int>(channel) / static_cast<int>(T), k = static_cast<int>(channel) % static_cast<int>(T);
      const acc_t first_tap = position / static_cast<acc_t>(int64_t(1) << l) - static_cast<acc_t>(radius);
      const auto window = tap_window(first_tap);
      acc_t value = invalid_tap_value(first_tap);
      if (window.valid) {
        const int64_t bins = n.W2 >> l, j = window.first + k;
        value = (acc_t(1) - window.a) * pooled_bin<acc_t>(read, bins, l, j) +
                window.a * pooled_bin<acc_t>(read, bins, l, j + 1);
      }
      out[(b * channels + channel) * HW + p] = value;
    }
  }
}

constexpr int kCorrGradThreads = 128;

// grad_corr[b, h, w, v] (contiguous): blockIdx.x decodes to the pixel (b, h, w), threads run along v
// (coalesced writes), and share the pixel's windows and tap gradients. kAccumulate: added to the fp32 (fp64)
// buffer grad_corr where a window touched the bin, as the volumes' gradient.
template <typename out_t, typename acc_t, bool kAccumulate>
__global__ void __launch_bounds__(kCorrGradThreads)
    corr_lookup_backward_cuda_kernel(const acc_t* __restrict__ grad, CorrShape n, const acc_t* __restrict__ disp,
                                     int64_t levels, int64_t radius, out_t* __restrict__ grad_corr) {
  const int64_t HW = n.H * n.W, T = 2 * radius + 1;
  const int64_t pixel = blockIdx.x, b = pixel / HW, p = pixel % HW;
  const acc_t position = static_cast<acc_t>(p % n.W) - disp[pixel];
  for (int64_t v = threadIdx.x; v < n.W2; v += blockDim.x) {
    acc_t sum = acc_t(0);
    bool touched = false;
    for (int64_t l = 0; l < levels; ++l) {
      const int64_t j = v >> l;
      if (j >= (n.W2 >> l)) continue;
      const acc_t size = static_cast<acc_t>(int64_t(1) << l);
      const auto window = tap_window(position / size - static_cast<acc_t>(radius));
      const int64_t k = j - window.first;
      if (!window.valid || k < 0 || k > T) continue;
      const acc_t* g = grad + (b * levels + l) * T * HW + p;
      sum += bin_gradient(window.a, k, T, [&](int64_t t) { return g[t * HW]; }) / size;
      touched = true;
    }
    out_t* element = grad_corr + pixel * n.W2 + v;
    if constexpr (kAccumulate) {
      if (touched) *element += sum;
    } else {
      *element = static_cast<out_t>(sum);
    }
  }
}

// grad_disp[b, 0, h, w] = -sum_{l, t} g * (P_l[first + t + 1] - P_l[first + t]) / 2^l.
template <typename scalar_t, typename acc_t>
__global__ void corr_lookup_disp_backward_cuda_kernel(const acc_t* __restrict__ grad,
                                                      const scalar_t* __restrict__ corr, CorrStrides s, CorrShape n,
                                                      const acc_t* __restrict__ disp, int64_t levels, int64_t radius,
                                                      acc_t* __restrict__ grad_disp) {
  const int64_t HW = n.H * n.W, T = 2 * radius + 1;
  IGEV_EXT_GRID_STRIDE_LOOP(index, n.B * HW) {
    const int64_t p = index % HW, b = index / HW, w = p % n.W;
    const scalar_t* line = corr + b * s.b + (p / n.W) * s.h + w * s.w;
    const auto read = [&](int64_t v) { return static_cast<acc_t>(line[v * s.v]); };
    acc_t sum = acc_t(0);
    for (int64_t l = 0; l < levels; ++l) {
      const acc_t size = static_cast<acc_t>(int64_t(1) << l);
      const auto window = tap_window((static_cast<acc_t>(w) - disp[index]) / size - static_cast<acc_t>(radius));
      if (!window.valid) continue;
      const int64_t bins = n.W2 >> l;
      const acc_t* g = grad + (b * levels + l) * T * HW + p;
      acc_t low = pooled_bin<acc_t>(read, bins, l, window.first);
      for (int64_t k = 0; k < T; ++k) {
        const acc_t high = pooled_bin<acc_t>(read, bins, l, window.first + k + 1);
        sum -= g[k * HW] * (high - low) / size;
        low = high;
      }
    }
    grad_disp[index] = sum;
  }
}

inline CorrStrides corr_strides(const at::Tensor& corr) {
  return {corr.stride(0), corr.stride(1), corr.stride(2), corr.stride(3)};
}

inline CorrShape corr_shape(const at::Tensor& corr) { return {corr.size(0), corr.size(1), corr.size(2), corr.size(3)}; }

std::vector<at::Tensor> geo_volume_lookup_forward_cuda(at::TensorList volumes, const at::Tensor& disp,
                                                       at::ArrayRef<double> scales, at::IntArrayRef levels,
                                                       int64_t radius) {
  check_geo_volumes(volumes, disp, scales, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  std::vector<at::Tensor> outputs;
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    auto out = empty_output({v.size(0), levels[i] * v.size(1) * (2 * radius + 1), v.size(3), v.size(4)},
                            v.options().dtype(lookup_dtype(v)));
    outputs.push_back(out);
    if (out.numel() == 0) continue;
    const auto x = disp.to(lookup_dtype(v)).contiguous();
    const dim3 grid = pixel_grid(v.size(3) * v.size(4), v.size(1), v.size(0));
    AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "geo_volume_lookup_forward_cuda", [&] {
      using acc_t = at::opmath_type<scalar_t>;
      geo_volume_lookup_forward_cuda_kernel<scalar_t, acc_t><<<grid, kElementThreads, 0, stream>>>(
          v.const_data_ptr<scalar_t>(), volume_strides(v), volume_shape(v), x.const_data_ptr<acc_t>(),
          static_cast<acc_t>(scales[i]), levels[i], radius, out.mutable_data_ptr<acc_t>());
      C10_CUDA_KERNEL_LAUNCH_CHECK();
    });
  }
  return outputs;
}

std::vector<at::Tensor> geo_volume_lookup_backward_cuda(at::TensorList grads, at::TensorList volumes,
                                                        const at::Tensor& disp, at::ArrayRef<double> scales,
                                                        at::IntArrayRef levels, int64_t radius) {
  check_geo_volumes(volumes, disp, scales, levels, radius);
  check_geo_volume_grads("geo_volume_lookup_backward", grads, volumes, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  std::vector<at::Tensor> grad_volumes;
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    auto grad_volume = empty_output(v.sizes(), v.options());
    grad_volumes.push_back(grad_volume);
    if (grad_volume.numel() == 0) continue;
    const auto g = grads[i].to(lookup_dtype(v)).contiguous();
    const auto x = disp.to(lookup_dtype(v)).contiguous();
    AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "geo_volume_lookup_backward_cuda", [&] {
      using acc_t = at::opmath_type<scalar_t>;
      geo_volume_lookup_backward_cuda_kernel<scalar_t, acc_t, false>
          <<<pixel_grid(v.size(3) * v.size(4), bin_chunks(v.size(2)), v.size(0) * v.size(1)), kElementThreads, 0,
             stream>>>(
              g.const_data_ptr<acc_t>(), volume_shape(v), x.const_data_ptr<acc_t>(), static_cast<acc_t>(scales[i]),
              levels[i], radius, grad_volume.mutable_data_ptr<scalar_t>());
      C10_CUDA_KERNEL_LAUNCH_CHECK();
    });
  }
  return grad_volumes;
}

at::Tensor geo_volume_lookup_disp_backward_cuda(at::TensorList grads, at::TensorList volumes, const at::Tensor& disp,
                                                at::ArrayRef<double> scales, at::IntArrayRef levels, int64_t radius) {
  check_geo_volumes(volumes, disp, scales, levels, radius);
  check_geo_volume_grads("geo_volume_lookup_disp_backward", grads, volumes, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  const auto dtype = lookup_dtype(volumes[0]);
  auto grad_disp = at::zeros(disp.sizes(), disp.options().dtype(dtype));
  const auto x = disp.to(dtype).contiguous();
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    if (v.numel() == 0) continue;
    TORCH_CHECK(lookup_dtype(v) == dtype, "geo_volume_lookup_disp_backward: mixing fp64 and other volumes");
    const auto g = grads[i].to(dtype).contiguous();
    AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "geo_volume_lookup_disp_backward_cuda",
                                    [&] {
                                      using acc_t = at::opmath_type<scalar_t>;
                                      geo_volume_lookup_disp_backward_cuda_kernel<scalar_t, acc_t>
                                          <<<element_blocks(x.numel()), kElementThreads, 0, stream>>>(
                                              g.const_data_ptr<acc_t>(), v.const_data_ptr<scalar_t>(),
                                              volume_strides(v), volume_shape(v), x.const_data_ptr<acc_t>(),
                                              static_cast<acc_t>(scales[i]), levels[i], radius,
                                              grad_disp.mutable_data_ptr<acc_t>());
                                      C10_CUDA_KERNEL_LAUNCH_CHECK();
                                    });
  }
  return grad_disp.to(disp.scalar_type());
}

at::Tensor corr_lookup_forward_cuda(const at::Tensor& corr, const at::Tensor& disp, int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  auto out = empty_output({corr.size(0), levels * (2 * radius + 1), corr.size(1), corr.size(2)},
                          corr.options().dtype(lookup_dtype(corr)));
  if (out.numel() == 0) return out;
  const auto x = disp.to(lookup_dtype(corr)).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_forward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    corr_lookup_forward_cuda_kernel<scalar_t, acc_t>
        <<<pixel_grid(corr.size(1) * corr.size(2), out.size(1), corr.size(0)), kElementThreads, 0, stream>>>(
        corr.const_data_ptr<scalar_t>(), corr_strides(corr), corr_shape(corr), x.const_data_ptr<acc_t>(), levels,
        radius, out.mutable_data_ptr<acc_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return out;
}

at::Tensor corr_lookup_backward_cuda(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                     int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  check_corr_lookup_grad("corr_lookup_backward", grad, corr, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  auto grad_corr = empty_output(corr.sizes(), corr.options());
  if (grad_corr.numel() == 0) return grad_corr;
  TORCH_CHECK(disp.numel() < (int64_t(1) << 31), "corr_lookup_backward: at most 2^31 - 1 pixels (a block each), got ",
              disp.sizes());
  const auto x = disp.to(lookup_dtype(corr)).contiguous();
  const auto g = grad.to(lookup_dtype(corr)).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_backward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    corr_lookup_backward_cuda_kernel<scalar_t, acc_t, false>
        <<<static_cast<unsigned int>(x.numel()), kCorrGradThreads, 0, stream>>>(
            g.const_data_ptr<acc_t>(), corr_shape(corr), x.const_data_ptr<acc_t>(), levels, radius,
            grad_corr.mutable_data_ptr<scalar_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return grad_corr;
}

void geo_volume_lookup_backward_accumulate_cuda(at::TensorList grad_volumes, at::TensorList grads,
                                                const at::Tensor& disp, at::ArrayRef<double> scales,
                                                at::IntArrayRef levels, int64_t radius) {
  check_geo_volume_accumulation(grad_volumes, grads, disp, scales, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  for (size_t i = 0; i < grad_volumes.size(); ++i) {
    const auto& grad_volume = grad_volumes[i];
    if (grad_volume.numel() == 0) continue;
    const auto g = grads[i].to(grad_volume.scalar_type()).contiguous();
    const auto x = disp.to(grad_volume.scalar_type()).contiguous();
    AT_DISPATCH_FLOATING_TYPES(grad_volume.scalar_type(), "geo_volume_lookup_backward_accumulate_cuda", [&] {
      const auto shape = volume_shape(grad_volume);
      geo_volume_lookup_backward_cuda_kernel<scalar_t, scalar_t, true>
          <<<pixel_grid(shape.H * shape.W, bin_chunks(shape.D), shape.B * shape.C), kElementThreads, 0, stream>>>(
              g.const_data_ptr<scalar_t>(), shape, x.const_data_ptr<scalar_t>(), static_cast<scalar_t>(scales[i]),
              levels[i], radius, grad_volume.mutable_data_ptr<scalar_t>());
      C10_CUDA_KERNEL_LAUNCH_CHECK();
    });
  }
}

void corr_lookup_backward_accumulate_cuda(at::Tensor& grad_corr, const at::Tensor& grad, const at::Tensor& disp,
                                          int64_t levels, int64_t radius) {
  check_corr_accumulation(grad_corr, grad, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  if (grad_corr.numel() == 0) return;
  TORCH_CHECK(disp.numel() < (int64_t(1) << 31),
              "corr_lookup_backward_accumulate: at most 2^31 - 1 pixels (a block each), got ", disp.sizes());
  const auto x = disp.to(grad_corr.scalar_type()).contiguous();
  const auto g = grad.to(grad_corr.scalar_type()).contiguous();
  AT_DISPATCH_FLOATING_TYPES(grad_corr.scalar_type(), "corr_lookup_backward_accumulate_cuda", [&] {
    corr_lookup_backward_cuda_kernel<scalar_t, scalar_t, true>
        <<<static_cast<unsigned int>(x.numel()), kCorrGradThreads, 0, stream>>>(
            g.const_data_ptr<scalar_t>(), corr_shape(grad_corr), x.const_data_ptr<scalar_t>(), levels, radius,
            grad_corr.mutable_data_ptr<scalar_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
}

at::Tensor corr_lookup_disp_backward_cuda(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                          int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  const auto dtype = lookup_dtype(corr);
  auto grad_disp = empty_output(disp.sizes(), disp.options().dtype(dtype));
  if (grad_disp.numel() == 0) return grad_disp.to(disp.scalar_type());
  const auto x = disp.to(dtype).contiguous();
  const auto g = grad.to(dtype).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_disp_backward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    corr_lookup_disp_backward_cuda_kernel<scalar_t, acc_t><<<element_blocks(x.numel()), kElementThreads, 0, stream>>>(
        g.const_data_ptr<acc_t>(), corr.const_data_ptr<scalar_t>(), corr_strides(corr), corr_shape(corr),
        x.const_data_ptr<acc_t>(), levels, radius, grad_disp.mutable_data_ptr<acc_t>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  return grad_disp.to(disp.scalar_type());
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("geo_volume_lookup", &geo_volume_lookup_forward_cuda);
  m.impl("geo_volume_lookup_backward", &geo_volume_lookup_backward_cuda);
  m.impl("geo_volume_lookup_disp_backward", &geo_volume_lookup_disp_backward_cuda);
  m.impl("corr_lookup", &corr_lookup_forward_cuda);
  m.impl("corr_lookup_backward", &corr_lookup_backward_cuda);
  m.impl("corr_lookup_disp_backward", &corr_lookup_disp_backward_cuda);
  m.impl("geo_volume_lookup_backward_accumulate", &geo_volume_lookup_backward_accumulate_cuda);
  m.impl("corr_lookup_backward_accumulate", &corr_lookup_backward_accumulate_cuda);
}

}  // namespace igev_ext
