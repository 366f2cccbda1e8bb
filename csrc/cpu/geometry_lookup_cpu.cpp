// Geometry lookups of the GRU iterations on the CPU (SPEC.md §4).
//
// geo_volume_lookup: every volume [B, C, D, H, W] is read in place (any layout
// and float dtype, no permuted or fp32 copy, no stored pyramid): pixel (b,h,w)
// samples its own disparity line V[b, :, :, h, w] at disp * scale / 2^l + t.
// corr_lookup: the stored all-pairs correlation [B, H, W, W2], line
// corr[b, h, w, :] sampled at w / 2^l - disp / 2^l + t.
// Each pixel owns its line, so the backward writes each line's gradient whole
// from a per-pixel fp32 buffer: deterministic, no atomics.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../geometry_checks.h"
#include "../output_tensor.h"
#include "linear_sampling.h"

namespace igev_ext {
namespace {


// out[b, (l*C + c)*T + t + r, h, w] = sample of level l of V[b, c, :, h, w] at x0 / 2^l + t, x0 = disp * scale.
// The 2r + 1 taps of a pixel share one fractional weight and 2r + 2 consecutive bins: each bin is read
// (and pooled) once. Loops run w innermost, so neighbouring pixels read neighbouring addresses.
template <typename scalar_t>
void geo_volume_lookup_forward_cpu_kernel(const at::Tensor& volume, const at::Tensor& disp, double scale,
                                          int64_t levels, int64_t radius, at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = volume.size(0), C = volume.size(1), D = volume.size(2), H = volume.size(3), W = volume.size(4);
  const int64_t T = 2 * radius + 1, OC = out.size(1), HW = H * W;
  const auto s = volume.strides();
  const scalar_t* V = volume.const_data_ptr<scalar_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();  // [B, 1, H, W] contiguous, accumulation type
  acc_t* Y = out.mutable_data_ptr<acc_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<int64_t> first(W);  // bin of tap -r
    std::vector<acc_t> weight(W), window(T + 1);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      for (int64_t l = 0; l < levels; ++l) {
        const int64_t bins = D >> l, size = int64_t(1) << l;
        for (int64_t w = 0; w < W; ++w) {
          const acc_t x = X[bh * W + w] * static_cast<acc_t>(scale) / static_cast<acc_t>(size) -
                          static_cast<acc_t>(radius);
          if (cpu::outside_any_line(x)) {  // no bin touched: every tap reads zeros
            first[w] = -bins - T - 1;
            weight[w] = acc_t(0);
            continue;
          }
          const acc_t f = std::floor(x);
          first[w] = static_cast<int64_t>(f);
          weight[w] = x - f;
        }
        for (int64_t c = 0; c < C; ++c) {
          const scalar_t* plane = V + b * s[0] + c * s[1] + h * s[3];  // V[b, c, :, h, :]
          acc_t* y = Y + ((b * OC + l * C * T + c * T) * H + h) * W;  // out[b, (l*C + c)*T, h, :]
          for (int64_t w = 0; w < W; ++w) {
            const scalar_t* line = plane + w * s[4];
            for (int64_t k = 0; k <= T; ++k) {
              const int64_t j = first[w] + k;
              acc_t sum = acc_t(0);
              if (j >= 0 && j < bins)
                for (int64_t m = 0; m < size; ++m) sum += static_cast<acc_t>(line[(j * size + m) * s[2]]);
              window[k] = sum / static_cast<acc_t>(size);
            }
            const acc_t a = weight[w];
            for (int64_t t = 0; t < T; ++t) y[t * HW + w] = (acc_t(1) - a) * window[t] + a * window[t + 1];
          }
        }
      }
    }
  });
}

// dV[b, c, :, h, :] of one row (b, h) and channel c is summed in a [D, W] buffer in a fixed order, then written.
template <typename scalar_t>
void geo_volume_lookup_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& disp, double scale,
                                           int64_t levels, int64_t radius, at::Tensor& grad_volume) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = grad_volume.size(0), C = grad_volume.size(1), D = grad_volume.size(2);
  const int64_t H = grad_volume.size(3), W = grad_volume.size(4), T = 2 * radius + 1, OC = grad.size(1);
  const int64_t HW = H * W;
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  scalar_t* GV = grad_volume.mutable_data_ptr<scalar_t>();  // contiguous [B, C, D, H, W]
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> plane(D * W), window(T + 1);  // plane[d * W + w]
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      for (int64_t c = 0; c < C; ++c) {
        std::fill(plane.begin(), plane.end(), acc_t(0));
        for (int64_t l = 0; l < levels; ++l) {
          const int64_t bins = D >> l, size = int64_t(1) << l;
          const acc_t* g = G + ((b * OC + l * C * T + c * T) * H + h) * W;  // grad[b, (l*C + c)*T, h, :]
          for (int64_t w = 0; w < W; ++w) {
            const acc_t x = X[bh * W + w] * static_cast<acc_t>(scale) / static_cast<acc_t>(size) -
                            static_cast<acc_t>(radius);
            if (cpu::outside_any_line(x)) continue;
            const acc_t f = std::floor(x), a = x - f;
            const int64_t first = static_cast<int64_t>(f);
            std::fill(window.begin(), window.end(), acc_t(0));
            for (int64_t t = 0; t < T; ++t) {
              window[t] += (acc_t(1) - a) * g[t * HW + w];
              window[t + 1] += a * g[t * HW + w];
            }
            for (int64_t k = 0; k <= T; ++k) {
              const int64_t j = first + k;
              if (j < 0 || j >= bins) continue;
              const acc_t share = window[k] / static_cast<acc_t>(size);
              for (int64_t m = 0; m < size; ++m) plane[(j * size + m) * W + w] += share;
            }
          }
        }
        for (int64_t d = 0; d < D; ++d) {
          scalar_t* out = GV + (((b * C + c) * D + d) * H + h) * W;
          for (int64_t w = 0; w < W; ++w) out[w] = static_cast<scalar_t>(plane[d * W + w]);
        }
      }
    }
  });
}

// out[b, l*T + t + r, h, w] = sample of level l of corr[b, h, w, :] at w / 2^l - disp / 2^l + t.
template <typename scalar_t>
void corr_lookup_forward_cpu_kernel(const at::Tensor& corr, const at::Tensor& disp, int64_t levels, int64_t radius,
                                    at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = corr.size(0), H = corr.size(1), W = corr.size(2), W2 = corr.size(3), T = 2 * radius + 1;
  const auto s = corr.strides();
  const scalar_t* K = corr.const_data_ptr<scalar_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  acc_t* Y = out.mutable_data_ptr<acc_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      for (int64_t w = 0; w < W; ++w) {
        const scalar_t* line = K + b * s[0] + h * s[1] + w * s[2];
        const auto read = [&](int64_t v) { return static_cast<acc_t>(line[v * s[3]]); };
        for (int64_t channel = 0; channel < levels * T; ++channel) Y[((b * levels * T + channel) * H + h) * W + w] = 0;
        cpu::for_each_corr_tap(w, X[bh * W + w], levels, radius, [&](int64_t l, int64_t tap, int64_t i, acc_t a) {
          Y[((b * levels * T + l * T + tap) * H + h) * W + w] =
              (acc_t(1) - a) * cpu::pooled_bin<acc_t>(read, W2, l, i) + a * cpu::pooled_bin<acc_t>(read, W2, l, i + 1);
        });
      }
    }
  });
}

template <typename scalar_t>
void corr_lookup_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& disp, int64_t levels, int64_t radius,
                                     at::Tensor& grad_corr) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = grad_corr.size(0), H = grad_corr.size(1), W = grad_corr.size(2), W2 = grad_corr.size(3);
  const int64_t T = 2 * radius + 1;
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  scalar_t* GK = grad_corr.mutable_data_ptr<scalar_t>();  // contiguous [B, H, W, W2]
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> line(W2);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      for (int64_t w = 0; w < W; ++w) {
        std::fill(line.begin(), line.end(), acc_t(0));
        cpu::for_each_corr_tap(w, X[bh * W + w], levels, radius, [&](int64_t l, int64_t tap, int64_t i, acc_t a) {
          const acc_t g = G[((b * levels * T + l * T + tap) * H + h) * W + w];
          cpu::sample_level_backward<acc_t>(line.data(), W2, l, static_cast<acc_t>(i) + a, g);
        });
        scalar_t* out = GK + (bh * W + w) * W2;
        for (int64_t v = 0; v < W2; ++v) out[v] = static_cast<scalar_t>(line[v]);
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
  const int64_t T = 2 * radius + 1, OC = grad.size(1), HW = H * W;
  const auto s = volume.strides();
  const scalar_t* V = volume.const_data_ptr<scalar_t>();
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  acc_t* GD = grad_disp.mutable_data_ptr<acc_t>();  // [B, 1, H, W], accumulated over volumes by the caller
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> window(T + 1);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      for (int64_t w = 0; w < W; ++w) {
        acc_t sum = acc_t(0);
        for (int64_t l = 0; l < levels; ++l) {
          const int64_t bins = D >> l, size = int64_t(1) << l;
          const acc_t slope_scale = static_cast<acc_t>(scale) / static_cast<acc_t>(size);
          const acc_t x = X[bh * W + w] * slope_scale - static_cast<acc_t>(radius);
          if (cpu::outside_any_line(x)) continue;
          const int64_t first = static_cast<int64_t>(std::floor(x));
          for (int64_t c = 0; c < C; ++c) {
            const scalar_t* line = V + b * s[0] + c * s[1] + h * s[3] + w * s[4];
            for (int64_t k = 0; k <= T; ++k) {
              const int64_t j = first + k;
              acc_t bin = acc_t(0);
              if (j >= 0 && j < bins)
                for (int64_t m = 0; m < size; ++m) bin += static_cast<acc_t>(line[(j * size + m) * s[2]]);
              window[k] = bin / static_cast<acc_t>(size);
            }
            const acc_t* g = G + ((b * OC + l * C * T + c * T) * H + h) * W + w;
            for (int64_t t = 0; t < T; ++t) sum += g[t * HW] * (window[t + 1] - window[t]) * slope_scale;
          }
        }
        GD[bh * W + w] += sum;
      }
    }
  });
}

std::vector<at::Tensor> geo_volume_lookup_forward_cpu(at::TensorList volumes, const at::Tensor& disp,
                                                      at::ArrayRef<double> scales, at::IntArrayRef levels,
                                                      int64_t radius) {
  check_geo_volumes(volumes, disp, scales, levels, radius);
  std::vector<at::Tensor> outputs;
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    auto out = empty_output({v.size(0), levels[i] * v.size(1) * (2 * radius + 1), v.size(3), v.size(4)},
                            v.options().dtype(lookup_dtype(v)));
    const auto x = disp.to(lookup_dtype(v)).contiguous();
    if (out.numel() > 0)
      AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "geo_volume_lookup_forward_cpu", [&] {
        geo_volume_lookup_forward_cpu_kernel<scalar_t>(v, x, scales[i], levels[i], radius, out);
      });
    outputs.push_back(out);
  }
  return outputs;
}

std::vector<at::Tensor> geo_volume_lookup_backward_cpu(at::TensorList grads, at::TensorList volumes,
                                                       const at::Tensor& disp, at::ArrayRef<double> scales,
                                                       at::IntArrayRef levels, int64_t radius) {
  check_geo_volumes(volumes, disp, scales, levels, radius);
  TORCH_CHECK(grads.size() == volumes.size(), "geo_volume_lookup_backward: expected ", volumes.size(),
              " gradients, got ", grads.size());
  std::vector<at::Tensor> grad_volumes;
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    const std::vector<int64_t> expected{v.size(0), levels[i] * v.size(1) * (2 * radius + 1), v.size(3), v.size(4)};
    TORCH_CHECK(grads[i].sizes() == at::IntArrayRef(expected), "geo_volume_lookup_backward: grads[", i,
                "] must have shape ", at::IntArrayRef(expected), ", got ", grads[i].sizes());
    auto grad_volume = empty_output(v.sizes(), v.options());
    if (grad_volume.numel() > 0) {
      const auto g = grads[i].to(lookup_dtype(v)).contiguous();
      const auto x = disp.to(lookup_dtype(v)).contiguous();
      AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "geo_volume_lookup_backward_cpu",
                                      [&] {
                                        geo_volume_lookup_backward_cpu_kernel<scalar_t>(g, x, scales[i], levels[i],
                                                                                       radius, grad_volume);
                                      });
    }
    grad_volumes.push_back(grad_volume);
  }
  return grad_volumes;
}

at::Tensor geo_volume_lookup_disp_backward_cpu(at::TensorList grads, at::TensorList volumes, const at::Tensor& disp,
                                               at::ArrayRef<double> scales, at::IntArrayRef levels, int64_t radius) {
  check_geo_volumes(volumes, disp, scales, levels, radius);
  TORCH_CHECK(grads.size() == volumes.size(), "geo_volume_lookup_disp_backward: expected ", volumes.size(),
              " gradients, got ", grads.size());
  const auto dtype = lookup_dtype(volumes[0]);
  auto grad_disp = at::zeros(disp.sizes(), disp.options().dtype(dtype));
  const auto x = disp.to(dtype).contiguous();
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    if (v.numel() == 0) continue;
    TORCH_CHECK(lookup_dtype(v) == dtype, "geo_volume_lookup_disp_backward: mixing fp64 and other volumes");
    const auto g = grads[i].to(dtype).contiguous();
    AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "geo_volume_lookup_disp_backward_cpu",
                                    [&] {
                                      geo_volume_lookup_disp_backward_cpu_kernel<scalar_t>(g, v, x, scales[i], levels[i],
                                                                                          radius, grad_disp);
                                    });
  }
  return grad_disp.to(disp.scalar_type());
}

at::Tensor corr_lookup_forward_cpu(const at::Tensor& corr, const at::Tensor& disp, int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  auto out = empty_output({corr.size(0), levels * (2 * radius + 1), corr.size(1), corr.size(2)},
                          corr.options().dtype(lookup_dtype(corr)));
  if (out.numel() == 0) return out;
  const auto x = disp.to(lookup_dtype(corr)).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_forward_cpu", [&] {
    corr_lookup_forward_cpu_kernel<scalar_t>(corr, x, levels, radius, out);
  });
  return out;
}

at::Tensor corr_lookup_backward_cpu(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                    int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  const std::vector<int64_t> expected{corr.size(0), levels * (2 * radius + 1), corr.size(1), corr.size(2)};
  TORCH_CHECK(grad.sizes() == at::IntArrayRef(expected), "corr_lookup_backward: grad must have shape ",
              at::IntArrayRef(expected), ", got ", grad.sizes());
  auto grad_corr = empty_output(corr.sizes(), corr.options());
  if (grad_corr.numel() == 0) return grad_corr;
  const auto x = disp.to(lookup_dtype(corr)).contiguous();
  const auto g = grad.to(lookup_dtype(corr)).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_backward_cpu", [&] {
    corr_lookup_backward_cpu_kernel<scalar_t>(g, x, levels, radius, grad_corr);
  });
  return grad_corr;
}

// grad_disp[b, 0, h, w] = -sum_{l,t} g * (P[i+1] - P[i]) / 2^l on the correlation line.
template <typename scalar_t>
void corr_lookup_disp_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                          int64_t levels, int64_t radius, at::Tensor& grad_disp) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = corr.size(0), H = corr.size(1), W = corr.size(2), W2 = corr.size(3), T = 2 * radius + 1;
  const auto s = corr.strides();
  const scalar_t* K = corr.const_data_ptr<scalar_t>();
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  acc_t* GD = grad_disp.mutable_data_ptr<acc_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      for (int64_t w = 0; w < W; ++w) {
        const scalar_t* line = K + b * s[0] + h * s[1] + w * s[2];
        const auto read = [&](int64_t v) { return static_cast<acc_t>(line[v * s[3]]); };
        acc_t sum = acc_t(0);
        cpu::for_each_corr_tap(w, X[bh * W + w], levels, radius, [&](int64_t l, int64_t tap, int64_t i, acc_t) {
          const acc_t slope = cpu::pooled_bin<acc_t>(read, W2, l, i + 1) - cpu::pooled_bin<acc_t>(read, W2, l, i);
          sum -= G[((b * levels * T + l * T + tap) * H + h) * W + w] * slope / static_cast<acc_t>(int64_t(1) << l);
        });
        GD[bh * W + w] = sum;
      }
    }
  });
}

at::Tensor corr_lookup_disp_backward_cpu(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                         int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  const auto dtype = lookup_dtype(corr);
  auto grad_disp = empty_output(disp.sizes(), disp.options().dtype(dtype));
  if (grad_disp.numel() == 0) return grad_disp.to(disp.scalar_type());
  const auto x = disp.to(dtype).contiguous();
  const auto g = grad.to(dtype).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_disp_backward_cpu", [&] {
    corr_lookup_disp_backward_cpu_kernel<scalar_t>(g, corr, x, levels, radius, grad_disp);
  });
  return grad_disp.to(disp.scalar_type());
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CPU, m) {
  m.impl("geo_volume_lookup", &geo_volume_lookup_forward_cpu);
  m.impl("geo_volume_lookup_disp_backward", &geo_volume_lookup_disp_backward_cpu);
  m.impl("corr_lookup_disp_backward", &corr_lookup_disp_backward_cpu);
  m.impl("geo_volume_lookup_backward", &geo_volume_lookup_backward_cpu);
  m.impl("corr_lookup", &corr_lookup_forward_cpu);
  m.impl("corr_lookup_backward", &corr_lookup_backward_cpu);
}

}  // namespace igev_ext
