// Correlation lookup with the all-pairs correlation computed on the fly from
// the features (SPEC.md §4): corr_l[b,h,w,j] = sum_c L[b,c,h,w] * R_l[b,c,h,j],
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

#include "../geometry_checks.h"
#include "../output_tensor.h"
#include "linear_sampling.h"
#include "vectorized_loops.h"

namespace igev_ext {
namespace {

// The row's features transposed to [w][c] in the accumulation type, and the right pyramid:
// right[l] is [W2 >> l][C], bin j the mean of level l-1 bins 2j, 2j+1.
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

// corr_l[w][j] of the row: the left pixel's feature against right pyramid bin j (zero outside it).
template <typename scalar_t, typename acc_t>
acc_t row_correlation(const RowFeatures<scalar_t, acc_t>& row, int64_t w, int64_t level, int64_t j) {
  if (j < 0 || j >= (row.W2 >> level)) return acc_t(0);
  return cpu::dot(row.left.data() + w * row.C, row.right[level].data() + j * row.C, row.C);
}

template <typename scalar_t>
void feature_corr_lookup_forward_cpu_kernel(const at::Tensor& left, const at::Tensor& right, const at::Tensor& disp,
                                            int64_t levels, int64_t radius, at::Tensor& out) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3), W2 = right.size(3);
  const int64_t T = 2 * radius + 1;
  const acc_t* X = disp.const_data_ptr<acc_t>();
  acc_t* Y = out.mutable_data_ptr<acc_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    RowFeatures<scalar_t, acc_t> row(C, W, W2, levels);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      row.load(left, right, b, h);
      for (int64_t w = 0; w < W; ++w) {
        for (int64_t channel = 0; channel < levels * T; ++channel) Y[((b * levels * T + channel) * H + h) * W + w] = 0;
        cpu::for_each_corr_tap(w, X[bh * W + w], levels, radius, [&](int64_t l, int64_t tap, int64_t i, acc_t a) {
          Y[((b * levels * T + l * T + tap) * H + h) * W + w] =
              (acc_t(1) - a) * row_correlation(row, w, l, i) + a * row_correlation(row, w, l, i + 1);
        });
      }
    }
  });
}

template <typename scalar_t>
void feature_corr_lookup_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& left, const at::Tensor& right,
                                             const at::Tensor& disp, int64_t levels, int64_t radius,
                                             at::Tensor& grad_left, at::Tensor& grad_right) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3), W2 = right.size(3);
  const int64_t T = 2 * radius + 1;
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  scalar_t* GL = grad_left.mutable_data_ptr<scalar_t>();   // contiguous [B, C, H, W]
  scalar_t* GR = grad_right.mutable_data_ptr<scalar_t>();  // contiguous [B, C, H, W2]
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    RowFeatures<scalar_t, acc_t> row(C, W, W2, levels);
    std::vector<acc_t> dl(W * C), dr(W2 * C);
    std::vector<std::vector<acc_t>> dr_level(levels);  // gradient of each right pyramid level, [W2 >> l][C]
    for (int64_t l = 0; l < levels; ++l) dr_level[l].resize((W2 >> l) * C);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      row.load(left, right, b, h);
      std::fill(dl.begin(), dl.end(), acc_t(0));
      for (auto& level : dr_level) std::fill(level.begin(), level.end(), acc_t(0));
      for (int64_t w = 0; w < W; ++w) {
        // d corr_l[w][j] = coefficient: dL[w] += coefficient * R_l[j], dR_l[j] += coefficient * L[w].
        const auto add = [&](int64_t l, int64_t j, acc_t coefficient) {
          if (j < 0 || j >= (W2 >> l)) return;
          cpu::scale_accumulate(dl.data() + w * C, coefficient, row.right[l].data() + j * C, C);
          cpu::scale_accumulate(dr_level[l].data() + j * C, coefficient, row.left.data() + w * C, C);
        };
        cpu::for_each_corr_tap(w, X[bh * W + w], levels, radius, [&](int64_t l, int64_t tap, int64_t i, acc_t a) {
          const acc_t g = G[((b * levels * T + l * T + tap) * H + h) * W + w];
          add(l, i, (acc_t(1) - a) * g);
          add(l, i + 1, a * g);
        });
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
  const int64_t T = 2 * radius + 1;
  const acc_t* G = grad.const_data_ptr<acc_t>();
  const acc_t* X = disp.const_data_ptr<acc_t>();
  acc_t* GD = grad_disp.mutable_data_ptr<acc_t>();
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    RowFeatures<scalar_t, acc_t> row(C, W, W2, levels);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      row.load(left, right, b, h);
      for (int64_t w = 0; w < W; ++w) {
        acc_t sum = acc_t(0);
        cpu::for_each_corr_tap(w, X[bh * W + w], levels, radius, [&](int64_t l, int64_t tap, int64_t i, acc_t) {
          const acc_t slope = row_correlation(row, w, l, i + 1) - row_correlation(row, w, l, i);
          sum -= G[((b * levels * T + l * T + tap) * H + h) * W + w] * slope / static_cast<acc_t>(int64_t(1) << l);
        });
        GD[bh * W + w] = sum;
      }
    }
  });
}

at::Tensor feature_corr_lookup_forward_cpu(const at::Tensor& left, const at::Tensor& right, const at::Tensor& disp,
                                           int64_t levels, int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  auto out = empty_output({left.size(0), levels * (2 * radius + 1), left.size(2), left.size(3)},
                          left.options().dtype(lookup_dtype(left)));
  if (out.numel() == 0) return out;
  const auto x = disp.to(lookup_dtype(left)).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(), "feature_corr_lookup_forward_cpu",
                                  [&] {
                                    feature_corr_lookup_forward_cpu_kernel<scalar_t>(left, right, x, levels, radius,
                                                                                     out);
                                  });
  return out;
}

std::tuple<at::Tensor, at::Tensor> feature_corr_lookup_backward_cpu(const at::Tensor& grad, const at::Tensor& left,
                                                                    const at::Tensor& right, const at::Tensor& disp,
                                                                    int64_t levels, int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  const std::vector<int64_t> expected{left.size(0), levels * (2 * radius + 1), left.size(2), left.size(3)};
  TORCH_CHECK(grad.sizes() == at::IntArrayRef(expected), "feature_corr_lookup_backward: grad must have shape ",
              at::IntArrayRef(expected), ", got ", grad.sizes());
  auto grad_left = empty_output(left.sizes(), left.options());
  auto grad_right = empty_output(right.sizes(), right.options());
  if (grad_left.numel() == 0 || grad_right.numel() == 0) {
    grad_left.zero_();
    grad_right.zero_();
    return {grad_left, grad_right};
  }
  const auto x = disp.to(lookup_dtype(left)).contiguous();
  const auto g = grad.to(lookup_dtype(left)).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(), "feature_corr_lookup_backward_cpu",
                                  [&] {
                                    feature_corr_lookup_backward_cpu_kernel<scalar_t>(g, left, right, x, levels, radius,
                                                                                      grad_left, grad_right);
                                  });
  return {grad_left, grad_right};
}

at::Tensor feature_corr_lookup_disp_backward_cpu(const at::Tensor& grad, const at::Tensor& left, const at::Tensor& right,
                                                const at::Tensor& disp, int64_t levels, int64_t radius) {
  check_corr_features(left, right, disp, levels, radius);
  const auto dtype = lookup_dtype(left);
  auto grad_disp = empty_output(disp.sizes(), disp.options().dtype(dtype));
  if (grad_disp.numel() == 0) return grad_disp.to(disp.scalar_type());
  const auto x = disp.to(dtype).contiguous();
  const auto g = grad.to(dtype).contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(), "feature_corr_lookup_disp_backward_cpu",
                                  [&] {
                                    feature_corr_lookup_disp_backward_cpu_kernel<scalar_t>(g, left, right, x, levels,
                                                                                           radius, grad_disp);
                                  });
  return grad_disp.to(disp.scalar_type());
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CPU, m) {
  m.impl("feature_corr_lookup_disp_backward", &feature_corr_lookup_disp_backward_cpu);
  m.impl("feature_corr_lookup", &feature_corr_lookup_forward_cpu);
  m.impl("feature_corr_lookup_backward", &feature_corr_lookup_backward_cpu);
}

}  // namespace igev_ext
