// Correlation lookup with the all-pairs correlation computed on the fly from
// the features (docs/ops.md §4): corr_l[b,h,w,j] = sum_c L[b,c,h,w] * R_l[b,c,h,j],
// R_l the right features average-pooled l times along width (by linearity this
// is pooling the correlation), sampled at w / 2^l - disp / 2^l + t. Only the
// 2r + 2 bins a pixel's taps touch are correlated; nothing O(H * W * W2) is stored.
// Work is split over rows (b, h); each row is handled in a fixed order by one
// thread, so the scattered right-feature gradient needs no atomics.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../feature_corr_lookup.h"
#include "linear_sampling.h"
#include "row_buffers.h"
#include "vectorized_loops.h"

namespace igev_ext {
namespace {

// The forward's layout of a row: left [C][W] and the right pyramid as lines [C][P_l] in the accumulation
// type, level l bin j at right[l][c * P_l + slots + j] (the mean of level l-1 bins 2j, 2j+1), zeros around
// it: P_l = slots + (W2 >> l) + slots + kWindowLanes, so every window (first clamped to [-slots, bins])
// reads all kWindowLanes lanes of window_dot in bounds, and one pixel's window dots are vector loops
// over consecutive bins.
template <typename scalar_t, typename acc_t>
struct RowLines {
  int64_t C, W, W2, slots;
  std::vector<acc_t> left;
  std::vector<std::vector<acc_t>> right;

  RowLines(int64_t C_, int64_t W_, int64_t W2_, int64_t levels, int64_t radius)
      : C(C_), W(W_), W2(W2_), slots(taps(radius) + 1), left(C_ * W_), right(levels) {
    for (int64_t l = 0; l < levels; ++l) right[l].assign(C * stride(l), acc_t(0));
  }

  int64_t stride(int64_t level) const { return 2 * slots + (W2 >> level) + cpu::kWindowLanes; }

  void load(const at::Tensor& L, const at::Tensor& R, int64_t b, int64_t h) {
    const auto sl = L.strides(), sr = R.strides();
    const scalar_t* rp = R.const_data_ptr<scalar_t>() + b * sr[0] + h * sr[2];
    cpu::load_rows(left.data(), L.const_data_ptr<scalar_t>() + b * sl[0] + h * sl[2], C, sl[1], W, sl[3]);
    for (int64_t c = 0; c < C; ++c)
      cpu::load_rows(right[0].data() + c * stride(0) + slots, rp + c * sr[1], 1, 0, W2, sr[3]);
    for (size_t l = 1; l < right.size(); ++l)
      for (int64_t c = 0; c < C; ++c) {
        const acc_t* fine = right[l - 1].data() + c * stride(l - 1) + slots;
        acc_t* coarse = right[l].data() + c * stride(l) + slots;
        for (int64_t j = 0; j < (W2 >> l); ++j) coarse[j] = (fine[2 * j] + fine[2 * j + 1]) / acc_t(2);
      }
  }

  // window[k * W + w] = corr_l[w][first[w] + k] = sum_c L[c][w] * R_l[c][first[w] + k], 0 outside the level.
  void correlate_windows(acc_t* window, int64_t level, const cpu::TapWindows<acc_t>& windows) const {
    acc_t lanes[cpu::kWindowLanes];
    for (int64_t w = 0; w < W; ++w) {
      const int64_t begin = windows.begin[w], end = windows.end[w];
      for (int64_t k0 = 0; k0 < slots; k0 += cpu::kWindowLanes) {
        if (k0 < end && begin < k0 + cpu::kWindowLanes)  // some lane inside the level
          cpu::window_dot(lanes, left.data() + w, W, right[level].data() + slots + windows.first[w] + k0,
                          stride(level), C);
        for (int64_t k = k0; k < std::min(k0 + cpu::kWindowLanes, slots); ++k)
          window[k * W + w] = (k >= begin && k < end) ? lanes[k - k0] : acc_t(0);
      }
    }
  }
};

// The backward's layout: the row's features transposed to [w][c] in the accumulation type, and the right
// pyramid right[l] [W2 >> l][C], so each bin's gradient terms are vector loops over the channels.
template <typename scalar_t, typename acc_t>
struct RowFeatures {
  int64_t C, W, W2;
  std::vector<acc_t> left;
  std::vector<std::vector<acc_t>> right;

  RowFeatures(int64_t C_, int64_t W_, int64_t W2_, int64_t levels) : C(C_), W(W_), W2(W2_), left(C_ * W_) {
    right.resize(levels);
    for (int64_t l = 0; l < levels; ++l) right[l].resize((W2_ >> l) * C_);
  }

  void load(const at::Tensor& L, const at::Tensor& R, int64_t b, int64_t h) {
    const auto sl = L.strides(), sr = R.strides();
    const scalar_t* lp = L.const_data_ptr<scalar_t>() + b * sl[0] + h * sl[2];
    const scalar_t* rp = R.const_data_ptr<scalar_t>() + b * sr[0] + h * sr[2];
    for (int64_t c = 0; c < C; ++c) {
      for (int64_t w = 0; w < W; ++w) left[w * C + c] = static_cast<acc_t>(lp[c * sl[1] + w * sl[3]]);
      for (int64_t w = 0; w < W2; ++w) right[0][w * C + c] = static_cast<acc_t>(rp[c * sr[1] + w * sr[3]]);
    }
    for (size_t l = 1; l < right.size(); ++l)
      for (int64_t j = 0; j < (W2 >> l); ++j)
        for (int64_t c = 0; c < C; ++c)
          right[l][j * C + c] = (right[l - 1][2 * j * C + c] + right[l - 1][(2 * j + 1) * C + c]) / acc_t(2);
  }
};

template <typename scalar_t>
void feature_corr_lookup_forward_cpu_kernel(const at::Tensor& left, const at::Tensor& right, const at::Tensor& disp,
                                            int64_t levels, int64_t radius, at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3), W2 = right.size(3);
  const int64_t T = taps(radius);
  const acc_t* X = disp.const_data_ptr<acc_t>();
  acc_t* Y = out.mutable_data_ptr<acc_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    RowLines<scalar_t, acc_t> row(C, W, W2, levels, radius);
    cpu::TapWindows<acc_t> windows(W, radius);
    // window[k * W + w]: correlation bin first[w] + k of pixel w; tap_rows: the row's taps before they are written.
    std::vector<acc_t> window((T + 1) * W), tap_rows(T * W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      row.load(left, right, b, h);
      for (int64_t l = 0; l < levels; ++l) {
        cpu::set_corr_windows(windows, X + bh * W, l, radius, W2 >> l);
        row.correlate_windows(window.data(), l, windows);
        cpu::write_taps(Y + ((b * levels + l) * T * H + h) * W, H * W, window.data(), windows,
                        tap_rows.data());  // out[b, l*T + t, h, :]
      }
    }
    cpu::stream_fence();
  });
}

template <typename scalar_t>
void feature_corr_lookup_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& left, const at::Tensor& right,
                                             const at::Tensor& disp, int64_t levels, int64_t radius,
                                             at::Tensor& grad_left, at::Tensor& grad_right) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3), W2 = right.size(3);
  const int64_t T = taps(radius);
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  scalar_t* GL = grad_left.mutable_data_ptr<scalar_t>();   // contiguous [B, C, H, W]
  scalar_t* GR = grad_right.mutable_data_ptr<scalar_t>();  // contiguous [B, C, H, W2]
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    RowFeatures<scalar_t, acc_t> row(C, W, W2, levels);
    cpu::TapWindows<acc_t> windows(W, radius);
    std::vector<acc_t> window((T + 1) * W), dl(W * C), dr(W2 * C);
    std::vector<std::vector<acc_t>> dr_level(levels);  // gradient of each right pyramid level, [W2 >> l][C]
    for (int64_t l = 0; l < levels; ++l) dr_level[l].resize((W2 >> l) * C);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      row.load(left, right, b, h);
      std::fill(dl.begin(), dl.end(), acc_t(0));
      for (int64_t l = 0; l < levels; ++l) {
        std::fill(dr_level[l].begin(), dr_level[l].end(), acc_t(0));
        cpu::set_corr_windows(windows, X + bh * W, l, radius, W2 >> l);
        cpu::tap_window_gradient(window.data(), G + ((b * levels + l) * T * H + h) * W, H * W,
                                 windows.weight.data(), T, W);
        // d corr_l[w][j] = coefficient: dL[w] += coefficient * R_l[j], dR_l[j] += coefficient * L[w].
        for (int64_t w = 0; w < W; ++w)
          for (int64_t k = windows.begin[w]; k < windows.end[w]; ++k) {
            const int64_t j = windows.first[w] + k;
            const acc_t coefficient = window[k * W + w];
            cpu::scale_accumulate(dl.data() + w * C, coefficient, row.right[l].data() + j * C, C);
            cpu::scale_accumulate(dr_level[l].data() + j * C, coefficient, row.left.data() + w * C, C);
          }
      }
      // Level-l bin j is the mean of right pixels 2^l j .. 2^l (j + 1) - 1.
      std::fill(dr.begin(), dr.end(), acc_t(0));
      for (int64_t l = 0; l < levels; ++l) {
        const int64_t span = int64_t(1) << l;
        for (int64_t j = 0; j < (W2 >> l); ++j)
          for (int64_t m = 0; m < span; ++m)
            cpu::scale_accumulate(dr.data() + (j * span + m) * C, acc_t(1) / static_cast<acc_t>(span),
                                  dr_level[l].data() + j * C, C);
      }
      for (int64_t c = 0; c < C; ++c) {
        for (int64_t w = 0; w < W; ++w) GL[((b * C + c) * H + h) * W + w] = static_cast<scalar_t>(dl[w * C + c]);
        for (int64_t w = 0; w < W2; ++w) GR[((b * C + c) * H + h) * W2 + w] = static_cast<scalar_t>(dr[w * C + c]);
      }
    }
  });
}

// grad_disp[b, 0, h, w] = -sum_{l,t} g * (corr_l[i+1] - corr_l[i]) / 2^l.
template <typename scalar_t>
void feature_corr_lookup_disp_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& left,
                                                  const at::Tensor& right, const at::Tensor& disp, int64_t levels,
                                                  int64_t radius, at::Tensor& grad_disp) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3), W2 = right.size(3);
  const int64_t T = taps(radius);
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  acc_t* GD = grad_disp.mutable_data_ptr<acc_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    RowLines<scalar_t, acc_t> row(C, W, W2, levels, radius);
    cpu::TapWindows<acc_t> windows(W, radius);
    std::vector<acc_t> window((T + 1) * W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      row.load(left, right, b, h);
      acc_t* sum = GD + bh * W;
      std::fill(sum, sum + W, acc_t(0));
      for (int64_t l = 0; l < levels; ++l) {
        cpu::set_corr_windows(windows, X + bh * W, l, radius, W2 >> l);
        row.correlate_windows(window.data(), l, windows);
        cpu::accumulate_slopes(sum, -acc_t(1) / static_cast<acc_t>(int64_t(1) << l),
                               G + ((b * levels + l) * T * H + h) * W, H * W, window.data(), T, W);
      }
    }
  });
}

at::Tensor feature_corr_lookup_forward_cpu(const at::Tensor& left, const at::Tensor& right, const at::Tensor& disp,
                                           int64_t levels, int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  return lookup_forward_host(
      left, feature_corr_lookup_shape(left, levels, radius), disp, [&](const at::Tensor& x, at::Tensor& out) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(),
                                        "feature_corr_lookup_forward_cpu", [&] {
                                          feature_corr_lookup_forward_cpu_kernel<scalar_t>(left, right, x, levels,
                                                                                           radius, out);
                                        });
      });
}

std::tuple<at::Tensor, at::Tensor> feature_corr_lookup_backward_cpu(const at::Tensor& grad, const at::Tensor& left,
                                                                    const at::Tensor& right, const at::Tensor& disp,
                                                                    int64_t levels, int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  check_lookup_grad("feature_corr_lookup_backward", grad, feature_corr_lookup_shape(left, levels, radius));
  return feature_corr_lookup_backward_host(
      grad, left, right, disp,
      [&](const at::Tensor& g, const at::Tensor& x, at::Tensor& grad_left, at::Tensor& grad_right) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(),
                                        "feature_corr_lookup_backward_cpu", [&] {
                                          feature_corr_lookup_backward_cpu_kernel<scalar_t>(
                                              g, left, right, x, levels, radius, grad_left, grad_right);
                                        });
      });
}

at::Tensor feature_corr_lookup_disp_backward_cpu(const at::Tensor& grad, const at::Tensor& left, const at::Tensor& right,
                                                const at::Tensor& disp, int64_t levels, int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  return lookup_disp_backward_host(
      left, grad, disp, [&](const at::Tensor& g, const at::Tensor& x, at::Tensor& grad_disp) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(),
                                        "feature_corr_lookup_disp_backward_cpu", [&] {
                                          feature_corr_lookup_disp_backward_cpu_kernel<scalar_t>(
                                              g, left, right, x, levels, radius, grad_disp);
                                        });
      });
}

}  // namespace

TORCH_LIBRARY_FRAGMENT(igev_ext, m) { define_feature_corr_lookup_schemas(m); }

TORCH_LIBRARY_IMPL(igev_ext, CPU, m) {
  m.impl("feature_corr_lookup_disp_backward", &feature_corr_lookup_disp_backward_cpu);
  m.impl("feature_corr_lookup", &feature_corr_lookup_forward_cpu);
  m.impl("feature_corr_lookup_backward", &feature_corr_lookup_backward_cpu);
}

}  // namespace igev_ext
