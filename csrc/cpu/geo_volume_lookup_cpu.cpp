// geo_volume_lookup on the CPU (docs/ops.md §4): every volume [B, C, D, H, W] is read in place (any
// layout and float dtype, no permuted or fp32 copy, no stored pyramid): pixel (b, h, w) samples its own
// disparity line V[b, :, :, h, w] at disp * scale / 2^l + t. The kernels work a row (b, h) at a time, every
// loop over the row's pixels w (linear_sampling.h): the outputs [B, ch, H, W] are written one contiguous
// row per channel. Each pixel owns its line, so the backward writes each line's gradient whole from a
// per-row fp32 buffer: deterministic, no atomics.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../geo_volume_lookup.h"
#include "linear_sampling.h"
#include "row_buffers.h"
#include "vectorized_loops.h"

namespace igev_ext {
namespace {

// Pixel (b, h, w) of a row looks up level l at x = disp * scale / 2^l - r (tap -r): the row's windows.
template <typename acc_t>
void set_geo_windows(cpu::TapWindows<acc_t>& windows, const acc_t* disp_row, double scale, int64_t level,
                     int64_t radius, int64_t bins) {
  const acc_t size = static_cast<acc_t>(int64_t(1) << level);
  windows.assign(bins, [&](int64_t w) {
    return disp_row[w] * static_cast<acc_t>(scale) / size - static_cast<acc_t>(radius);
  });
}

// out[b, (l*C + c)*T + t + r, h, w] = sample of level l of V[b, c, :, h, w] at x0 / 2^l + t, x0 = disp * scale.
// Per row (b, h), level and channel: the 2r + 2 window bins of every pixel are read (and pooled) once
// into a [2r + 2][W] buffer, then each tap is one vector loop writing a contiguous output row.
template <typename scalar_t>
void geo_volume_lookup_forward_cpu_kernel(const at::Tensor& volume, const at::Tensor& disp, double scale,
                                          int64_t levels, int64_t radius, at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = volume.size(0), C = volume.size(1), D = volume.size(2), H = volume.size(3), W = volume.size(4);
  const int64_t T = taps(radius), OC = out.size(1), HW = H * W;
  const auto s = volume.strides();
  const scalar_t* V = volume.const_data_ptr<scalar_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();  // [B, 1, H, W] contiguous, accumulation type
  acc_t* Y = out.mutable_data_ptr<acc_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    cpu::TapWindows<acc_t> windows(W, radius);
    // window[k * W + w]: bin first[w] + k of pixel w; tap_rows[t * W + w]: the row's taps before they are written.
    std::vector<acc_t> window((T + 1) * W), tap_rows(T * W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      for (int64_t l = 0; l < levels; ++l) {
        set_geo_windows(windows, X + bh * W, scale, l, radius, D >> l);
        if (s[4] == 1) windows.group(V + b * s[0] + h * s[3]);  // lines contiguous in w: the vector gather
        for (int64_t c = 0; c < C; ++c) {
          // The line of pixel w is V[b, c, :, h, w]: plane + w * s[4], bins s[2] apart.
          cpu::gather_windows(window.data(), V + b * s[0] + c * s[1] + h * s[3], s[4], s[2], l, windows);
          cpu::write_taps(Y + ((b * OC + (l * C + c) * T) * H + h) * W, HW, window.data(), windows,
                          tap_rows.data());  // out[b, (l*C + c)*T + t, h, :]
        }
      }
    }
    cpu::stream_fence();
  });
}

// Pixels per run of the volume gradient's rows that the backward writes as one: a 64-byte line of fp32.
constexpr int64_t kGradientRun = 16;

// dV[b, c, :, h, :] of one row (b, h) and channel c is summed in a [D, W] buffer in a fixed order, then written
// whole (zeros included, plain stores: see stream_rows): the window gradient of each level from the taps'
// rows, scattered into the buffer. kAccumulate: added to the fp32 (fp64) gradient buffer grad_volume instead,
// by runs of kGradientRun pixels, each only in the bins [lo, hi) its windows touch (the others would add
// exact zeros), so a training step's iterations sum in place in the order autograd would sum their gradients.
// Only those bins of the buffer are nonzero: they are zeroed again after the write.
template <typename out_t, typename acc_t, bool kAccumulate>
void geo_volume_lookup_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& disp, double scale,
                                           int64_t levels, int64_t radius, at::Tensor& grad_volume) {
  const int64_t B = grad_volume.size(0), C = grad_volume.size(1), D = grad_volume.size(2);
  const int64_t H = grad_volume.size(3), W = grad_volume.size(4), T = taps(radius), OC = grad.size(1);
  const int64_t HW = H * W, runs = (W + kGradientRun - 1) / kGradientRun;
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  out_t* GV = grad_volume.mutable_data_ptr<out_t>();  // contiguous [B, C, D, H, W]
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<cpu::TapWindows<acc_t>> windows(levels, cpu::TapWindows<acc_t>(W, radius));
    std::vector<acc_t> plane(D * W), window((T + 1) * W);  // plane[d * W + w]; window as in the forward
    std::vector<int64_t> lo(runs), hi(runs);                 // the bins [lo, hi) run q's windows touch
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      std::fill(lo.begin(), lo.end(), D);
      std::fill(hi.begin(), hi.end(), int64_t(0));
      for (int64_t l = 0; l < levels; ++l) {
        set_geo_windows(windows[l], X + bh * W, scale, l, radius, D >> l);
        cpu::widen_touched<kGradientRun>(lo.data(), hi.data(), windows[l], l);
      }
      for (int64_t c = 0; c < C; ++c) {
        for (int64_t l = 0; l < levels; ++l) {
          cpu::tap_window_gradient(window.data(), G + ((b * OC + (l * C + c) * T) * H + h) * W, HW,
                                   windows[l].weight.data(), T, W);  // grad[b, (l*C + c)*T + t, h, :]
          cpu::scatter_windows(plane.data(), 1, W, l, windows[l], window.data());
        }
        out_t* rows = GV + ((b * C + c) * D * H + h) * W;  // dV[b, c, :, h, :]
        if constexpr (!kAccumulate) cpu::store_rows(rows, plane.data(), D, HW, W);
        for (int64_t q = 0; q < runs; ++q) {
          if (lo[q] >= hi[q]) continue;
          const int64_t w0 = q * kGradientRun, width = std::min(kGradientRun, W - w0);
          acc_t* run = plane.data() + lo[q] * W + w0;
          if constexpr (kAccumulate) {
            // The lines of the run after next are requested now: H*W elements apart from bin to bin, where no
            // hardware prefetcher follows.
            if (q + 2 < runs)
              for (int64_t d = lo[q + 2]; d < hi[q + 2]; ++d) cpu::prefetch(rows + d * HW + w0 + 2 * kGradientRun);
            cpu::add_rows(rows + lo[q] * HW + w0, run, hi[q] - lo[q], HW, width, W);
          }
          cpu::zero_rows(run, hi[q] - lo[q], W, width);
        }
      }
    }
  });
}

// grad_disp[b, 0, h, w] += sum_{l,c,t} g * (P[i+1] - P[i]) * scale / 2^l: the slope of each tap's segment.
template <typename scalar_t>
void geo_volume_lookup_disp_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& volume,
                                                const at::Tensor& disp, double scale, int64_t levels, int64_t radius,
                                                at::Tensor& grad_disp) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = volume.size(0), C = volume.size(1), D = volume.size(2), H = volume.size(3), W = volume.size(4);
  const int64_t T = taps(radius), OC = grad.size(1), HW = H * W;
  const auto s = volume.strides();
  const scalar_t* V = volume.const_data_ptr<scalar_t>();
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  acc_t* GD = grad_disp.mutable_data_ptr<acc_t>();  // [B, 1, H, W], accumulated over volumes by the caller
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    cpu::TapWindows<acc_t> windows(W, radius);
    std::vector<acc_t> window((T + 1) * W), sum(W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      std::fill(sum.begin(), sum.end(), acc_t(0));
      for (int64_t l = 0; l < levels; ++l) {
        set_geo_windows(windows, X + bh * W, scale, l, radius, D >> l);
        if (s[4] == 1) windows.group(V + b * s[0] + h * s[3]);
        const acc_t slope_scale = static_cast<acc_t>(scale) / static_cast<acc_t>(int64_t(1) << l);
        for (int64_t c = 0; c < C; ++c) {
          cpu::gather_windows(window.data(), V + b * s[0] + c * s[1] + h * s[3], s[4], s[2], l, windows);
          cpu::accumulate_slopes(sum.data(), slope_scale, G + ((b * OC + (l * C + c) * T) * H + h) * W, HW,
                                 window.data(), T, W);
        }
      }
      for (int64_t w = 0; w < W; ++w) GD[bh * W + w] += sum[w];
    }
  });
}

std::vector<at::Tensor> geo_volume_lookup_forward_cpu(at::TensorList volumes, const at::Tensor& disp,
                                                      at::ArrayRef<double> scales, at::IntArrayRef levels,
                                                      int64_t radius) {
  check_geo_volumes(volumes, disp, scales, levels, radius);
  return geo_volume_lookup_forward_host(
      volumes, disp, scales, levels, radius,
      [&](const at::Tensor& v, const at::Tensor& x, double scale, int64_t level_count, at::Tensor& out) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "geo_volume_lookup_forward_cpu",
                                        [&] {
                                          geo_volume_lookup_forward_cpu_kernel<scalar_t>(v, x, scale, level_count,
                                                                                        radius, out);
                                        });
      });
}

std::vector<at::Tensor> geo_volume_lookup_backward_cpu(at::TensorList grads, at::TensorList volumes,
                                                       const at::Tensor& disp, at::ArrayRef<double> scales,
                                                       at::IntArrayRef levels, int64_t radius) {
  check_geo_volume_backward("geo_volume_lookup_backward", grads, volumes, disp, scales, levels, radius);
  return geo_volume_lookup_backward_host(
      grads, volumes, disp, scales, levels,
      [&](const at::Tensor& v, const at::Tensor& g, const at::Tensor& x, double scale, int64_t level_count,
          at::Tensor& grad_volume) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "geo_volume_lookup_backward_cpu",
                                        [&] {
                                          geo_volume_lookup_backward_cpu_kernel<scalar_t, at::opmath_type<scalar_t>,
                                                                                false>(g, x, scale, level_count,
                                                                                       radius, grad_volume);
                                        });
      });
}

at::Tensor geo_volume_lookup_disp_backward_cpu(at::TensorList grads, at::TensorList volumes, const at::Tensor& disp,
                                               at::ArrayRef<double> scales, at::IntArrayRef levels, int64_t radius) {
  check_geo_volume_backward("geo_volume_lookup_disp_backward", grads, volumes, disp, scales, levels, radius);
  return geo_volume_lookup_disp_backward_host(
      grads, volumes, disp, scales, levels,
      [&](const at::Tensor& g, const at::Tensor& v, const at::Tensor& x, double scale, int64_t level_count,
          at::Tensor& grad_disp) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(),
                                        "geo_volume_lookup_disp_backward_cpu", [&] {
                                          geo_volume_lookup_disp_backward_cpu_kernel<scalar_t>(
                                              g, v, x, scale, level_count, radius, grad_disp);
                                        });
      });
}

void geo_volume_lookup_backward_accumulate_cpu(at::TensorList grad_volumes, at::TensorList grads,
                                               at::TensorList disps, at::ArrayRef<double> scales,
                                               at::IntArrayRef levels, int64_t radius) {
  check_geo_volume_accumulation(grad_volumes, grads, disps, scales, levels, radius);
  geo_volume_lookup_backward_accumulate_host(
      grad_volumes, grads, disps, scales, levels,
      [&](const std::vector<at::Tensor>& gs, const std::vector<at::Tensor>& xs, double scale, int64_t level_count,
          at::Tensor& grad_volume) {
        AT_DISPATCH_FLOATING_TYPES(grad_volume.scalar_type(), "geo_volume_lookup_backward_accumulate_cpu", [&] {
          // one lookup after another: each adds the bin rows its windows touched (cache-sized row runs)
          for (size_t k = 0; k < gs.size(); ++k)
            geo_volume_lookup_backward_cpu_kernel<scalar_t, scalar_t, true>(gs[k], xs[k], scale, level_count,
                                                                            radius, grad_volume);
        });
      });
}

}  // namespace

TORCH_LIBRARY_FRAGMENT(igev_ext, m) { define_geo_volume_lookup_schemas(m); }

TORCH_LIBRARY_IMPL(igev_ext, CPU, m) {
  m.impl("geo_volume_lookup", &geo_volume_lookup_forward_cpu);
  m.impl("geo_volume_lookup_backward", &geo_volume_lookup_backward_cpu);
  m.impl("geo_volume_lookup_backward_accumulate", &geo_volume_lookup_backward_accumulate_cpu);
  m.impl("geo_volume_lookup_disp_backward", &geo_volume_lookup_disp_backward_cpu);
}

}  // namespace igev_ext
