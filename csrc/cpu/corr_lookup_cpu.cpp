// corr_lookup on the CPU (docs/ops.md §4): the stored all-pairs correlation [B, H, W, W2], line
// corr[b, h, w, :] sampled at w / 2^l - disp / 2^l + t, a row (b, h) at a time as geo_volume_lookup's
// kernels (cpu/geo_volume_lookup_cpu.cpp, linear_sampling.h). Each pixel owns its line, so the backward
// writes each line's gradient whole from a per-row fp32 buffer: deterministic, no atomics.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../corr_lookup.h"
#include "linear_sampling.h"
#include "row_buffers.h"
#include "vectorized_loops.h"

namespace igev_ext {
namespace {

// out[b, l*T + t + r, h, w] = sample of level l of corr[b, h, w, :] at w / 2^l - disp / 2^l + t, row by row
// as the volume lookup (here each pixel's line is contiguous).
template <typename scalar_t>
void corr_lookup_forward_cpu_kernel(const at::Tensor& corr, const at::Tensor& disp, int64_t levels, int64_t radius,
                                    at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = corr.size(0), H = corr.size(1), W = corr.size(2), W2 = corr.size(3), T = taps(radius);
  const auto s = corr.strides();
  const scalar_t* K = corr.const_data_ptr<scalar_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  acc_t* Y = out.mutable_data_ptr<acc_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    cpu::TapWindows<acc_t> windows(W, radius);
    std::vector<acc_t> window((T + 1) * W), tap_rows(T * W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      for (int64_t l = 0; l < levels; ++l) {
        cpu::set_corr_windows(windows, X + bh * W, l, radius, W2 >> l);
        cpu::gather_windows(window.data(), K + b * s[0] + h * s[1], s[2], s[3], l, windows);  // line corr[b, h, w, :]
        cpu::write_taps(Y + ((b * levels + l) * T * H + h) * W, H * W, window.data(), windows,
                        tap_rows.data());  // out[b, l*T + t, h, :]
      }
    }
    cpu::stream_fence();
  });
}

// dcorr[b, h, :, :] of one row is summed in a [W, W2] buffer (each pixel's line its own), then written whole
// (plain stores, as dV); kAccumulate: added to the fp32 (fp64) buffer grad_corr, each pixel's touched bins only.
// Only those bins of the buffer are nonzero: they are zeroed again after the write.
template <typename out_t, typename acc_t, bool kAccumulate>
void corr_lookup_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& disp, int64_t levels, int64_t radius,
                                     at::Tensor& grad_corr) {
  const int64_t B = grad_corr.size(0), H = grad_corr.size(1), W = grad_corr.size(2), W2 = grad_corr.size(3);
  const int64_t T = taps(radius);
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  out_t* GK = grad_corr.mutable_data_ptr<out_t>();  // contiguous [B, H, W, W2]
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    cpu::TapWindows<acc_t> windows(W, radius);
    std::vector<acc_t> lines(W * W2), window((T + 1) * W);  // lines[w * W2 + v]
    std::vector<int64_t> lo(W), hi(W);                       // pixel w's touched bins [lo, hi)
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      std::fill(lo.begin(), lo.end(), W2);
      std::fill(hi.begin(), hi.end(), int64_t(0));
      for (int64_t l = 0; l < levels; ++l) {
        cpu::set_corr_windows(windows, X + bh * W, l, radius, W2 >> l);
        cpu::tap_window_gradient(window.data(), G + ((b * levels + l) * T * H + h) * W, H * W,
                                 windows.weight.data(), T, W);
        cpu::scatter_windows(lines.data(), W2, 1, l, windows, window.data());
        cpu::widen_touched<1>(lo.data(), hi.data(), windows, l);
      }
      out_t* rows = GK + bh * W * W2;  // dcorr[b, h, :, :]
      if constexpr (!kAccumulate) cpu::store_rows(rows, lines.data(), W, W2, W2);
      for (int64_t w = 0; w < W; ++w) {
        if (lo[w] >= hi[w]) continue;
        acc_t* line = lines.data() + w * W2 + lo[w];
        if constexpr (kAccumulate) cpu::add_rows(rows + w * W2 + lo[w], line, 1, 0, hi[w] - lo[w]);
        cpu::zero_rows(line, 1, 0, hi[w] - lo[w]);
      }
    }
  });
}

// grad_disp[b, 0, h, w] = -sum_{l,t} g * (P[i+1] - P[i]) / 2^l on the correlation line.
template <typename scalar_t>
void corr_lookup_disp_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                          int64_t levels, int64_t radius, at::Tensor& grad_disp) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = corr.size(0), H = corr.size(1), W = corr.size(2), W2 = corr.size(3), T = taps(radius);
  const auto s = corr.strides();
  const scalar_t* K = corr.const_data_ptr<scalar_t>();
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  acc_t* GD = grad_disp.mutable_data_ptr<acc_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    cpu::TapWindows<acc_t> windows(W, radius);
    std::vector<acc_t> window((T + 1) * W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      acc_t* sum = GD + bh * W;
      std::fill(sum, sum + W, acc_t(0));
      for (int64_t l = 0; l < levels; ++l) {
        cpu::set_corr_windows(windows, X + bh * W, l, radius, W2 >> l);
        cpu::gather_windows(window.data(), K + b * s[0] + h * s[1], s[2], s[3], l, windows);
        cpu::accumulate_slopes(sum, -acc_t(1) / static_cast<acc_t>(int64_t(1) << l),
                               G + ((b * levels + l) * T * H + h) * W, H * W, window.data(), T, W);
      }
    }
  });
}

at::Tensor corr_lookup_forward_cpu(const at::Tensor& corr, const at::Tensor& disp, int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  return lookup_forward_host(
      corr, corr_lookup_shape(corr, levels, radius), disp, [&](const at::Tensor& x, at::Tensor& out) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_forward_cpu", [&] {
          corr_lookup_forward_cpu_kernel<scalar_t>(corr, x, levels, radius, out);
        });
      });
}

at::Tensor corr_lookup_backward_cpu(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                    int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  check_lookup_grad("corr_lookup_backward", grad, corr_lookup_shape(corr, levels, radius));
  return corr_lookup_backward_host(
      grad, corr, disp, [&](const at::Tensor& g, const at::Tensor& x, at::Tensor& grad_corr) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_backward_cpu", [&] {
          corr_lookup_backward_cpu_kernel<scalar_t, at::opmath_type<scalar_t>, false>(g, x, levels, radius, grad_corr);
        });
      });
}

void corr_lookup_backward_accumulate_cpu(at::Tensor& grad_corr, at::TensorList grads, at::TensorList disps,
                                         int64_t levels, int64_t radius) {
  check_corr_accumulation(grad_corr, grads, disps, levels, radius);
  corr_lookup_backward_accumulate_host(
      grad_corr, grads, disps, [&](const std::vector<at::Tensor>& gs, const std::vector<at::Tensor>& xs) {
        AT_DISPATCH_FLOATING_TYPES(grad_corr.scalar_type(), "corr_lookup_backward_accumulate_cpu", [&] {
          for (size_t k = 0; k < gs.size(); ++k)  // one lookup after another, each adding the bins it touched
            corr_lookup_backward_cpu_kernel<scalar_t, scalar_t, true>(gs[k], xs[k], levels, radius, grad_corr);
        });
      });
}

at::Tensor corr_lookup_disp_backward_cpu(const at::Tensor& grad, const at::Tensor& corr, const at::Tensor& disp,
                                         int64_t levels, int64_t radius) {
  check_corr(corr, disp, levels, radius);
  return lookup_disp_backward_host(
      corr, grad, disp, [&](const at::Tensor& g, const at::Tensor& x, at::Tensor& grad_disp) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, corr.scalar_type(), "corr_lookup_disp_backward_cpu",
                                        [&] {
          corr_lookup_disp_backward_cpu_kernel<scalar_t>(g, corr, x, levels, radius, grad_disp);
        });
      });
}

}  // namespace

TORCH_LIBRARY_FRAGMENT(igev_ext, m) { define_corr_lookup_schemas(m); }

TORCH_LIBRARY_IMPL(igev_ext, CPU, m) {
  m.impl("corr_lookup", &corr_lookup_forward_cpu);
  m.impl("corr_lookup_backward", &corr_lookup_backward_cpu);
  m.impl("corr_lookup_backward_accumulate", &corr_lookup_backward_accumulate_cpu);
  m.impl("corr_lookup_disp_backward", &corr_lookup_disp_backward_cpu);
}

}  // namespace igev_ext
