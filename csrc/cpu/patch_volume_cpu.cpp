// Adaptive patch-matching volume on the CPU (SPEC.md §2):
//   out[b,o,j,h,w] = sum_{c<G} sum_{t<k} W[o,c,t] * V[b,c,k*j+t,h,w],
// V the group-wise correlation volume of max_disp = k * J bins, which is never
// stored: each row (b, h) recomputes its V lines from the features, in the
// forward and in the backward (SPEC.md §2: the fused volume op).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../output_tensor.h"
#include "../patch_volume_checks.h"
#include "row_buffers.h"
#include "vectorized_loops.h"

namespace igev_ext {
namespace {

// vd[i] = V[c][d][d + i] = mean over group c of L[ch][d + i] * R[ch][i], i < W - d.
template <typename acc_t>
void correlation_line(acc_t* vd, const acc_t* lrow, const acc_t* rrow, int64_t c, int64_t Cg, int64_t W,
                      int64_t d, acc_t inv_cg) {
  const int64_t n = W - d;
  std::fill(vd, vd + n, acc_t(0));
  for (int64_t ch = c * Cg; ch < (c + 1) * Cg; ++ch)
    cpu::multiply_accumulate(vd, lrow + ch * W + d, rrow + ch * W, n);
  for (int64_t i = 0; i < n; ++i) vd[i] *= inv_cg;
}

template <typename scalar_t>
void patch_volume_forward_cpu_kernel(const at::Tensor& left, const at::Tensor& right, const at::Tensor& weight,
                                     at::Tensor& out, int64_t max_disp, int64_t num_groups) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3);
  const int64_t G = num_groups, Cg = C / G, O = weight.size(0), k = weight.size(2), J = max_disp / k;
  const int64_t Dv = std::min(max_disp, W);  // bins d >= W are all zero
  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(Cg);
  const acc_t* Wt = weight.const_data_ptr<acc_t>();  // [O, G, k]
  const scalar_t* L = left.const_data_ptr<scalar_t>();
  const scalar_t* R = right.const_data_ptr<scalar_t>();
  scalar_t* Y = out.mutable_data_ptr<scalar_t>();

  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> lrow(C * W), rrow(C * W), acc(O * J * W), vd(W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      cpu::load_rows(lrow.data(), L + (b * C * H + h) * W, C, H * W, W);  // (b, c, h, :)
      cpu::load_rows(rrow.data(), R + (b * C * H + h) * W, C, H * W, W);
      std::fill(acc.begin(), acc.end(), acc_t(0));  // acc[(o*J + j)*W + w]
      for (int64_t c = 0; c < G; ++c) {
        for (int64_t d = 0; d < Dv; ++d) {
          correlation_line(vd.data(), lrow.data(), rrow.data(), c, Cg, W, d, inv_cg);
          const int64_t j = d / k, t = d % k;
          for (int64_t o = 0; o < O; ++o)
            cpu::scale_accumulate(acc.data() + (o * J + j) * W + d, Wt[(o * G + c) * k + t], vd.data(), W - d);
        }
      }
      for (int64_t o = 0; o < O; ++o)
        for (int64_t j = 0; j < J; ++j) {
          scalar_t* line = Y + (((b * O + o) * J + j) * H + h) * W;  // (b, o, j, h, :)
          const acc_t* a = acc.data() + (o * J + j) * W;
          for (int64_t w = 0; w < W; ++w) line[w] = static_cast<scalar_t>(a[w]);
        }
    }
  });
}

template <typename scalar_t>
void patch_volume_backward_cpu_kernel(const at::Tensor& grad, const at::Tensor& left, const at::Tensor& right,
                                      const at::Tensor& weight, at::Tensor& grad_left, at::Tensor& grad_right,
                                      at::Tensor& weight_partials, int64_t max_disp, int64_t num_groups) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3);
  const int64_t G = num_groups, Cg = C / G, O = weight.size(0), k = weight.size(2), J = max_disp / k;
  const int64_t Dv = std::min(max_disp, W);
  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(Cg);
  const acc_t* Wt = weight.const_data_ptr<acc_t>();
  const scalar_t* GY = grad.const_data_ptr<scalar_t>();
  const scalar_t* L = left.const_data_ptr<scalar_t>();
  const scalar_t* R = right.const_data_ptr<scalar_t>();
  scalar_t* GL = grad_left.mutable_data_ptr<scalar_t>();
  scalar_t* GR = grad_right.mutable_data_ptr<scalar_t>();
  acc_t* partials = weight_partials.mutable_data_ptr<acc_t>();  // [B*H, O, G, k]: one slot per row

  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> lrow(C * W), rrow(C * W), grow(O * J * W), dl(C * W), dr(C * W), vd(W), dvd(W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      cpu::load_rows(lrow.data(), L + (b * C * H + h) * W, C, H * W, W);
      cpu::load_rows(rrow.data(), R + (b * C * H + h) * W, C, H * W, W);
      cpu::load_rows(grow.data(), GY + (b * O * J * H + h) * W, O * J, H * W, W);  // (b, o, j, h, :)
      std::fill(dl.begin(), dl.end(), acc_t(0));
      std::fill(dr.begin(), dr.end(), acc_t(0));
      acc_t* dw = partials + bh * O * G * k;  // zero-initialised by the caller
      for (int64_t c = 0; c < G; ++c) {
        for (int64_t d = 0; d < Dv; ++d) {
          const int64_t j = d / k, t = d % k, n = W - d;
          correlation_line(vd.data(), lrow.data(), rrow.data(), c, Cg, W, d, inv_cg);
          // dV[c][d][d + i] = sum_o W[o,c,t] * gY[o][j][d + i], pre-scaled by the mean's 1/Cg.
          std::fill(dvd.begin(), dvd.begin() + n, acc_t(0));
          for (int64_t o = 0; o < O; ++o) {
            const acc_t* gline = grow.data() + (o * J + j) * W + d;
            dw[(o * G + c) * k + t] += cpu::dot(gline, vd.data(), n);
            cpu::scale_accumulate(dvd.data(), Wt[(o * G + c) * k + t] * inv_cg, gline, n);
          }
          for (int64_t ch = c * Cg; ch < (c + 1) * Cg; ++ch) {
            cpu::multiply_accumulate(dl.data() + ch * W + d, dvd.data(), rrow.data() + ch * W, n);
            cpu::multiply_accumulate(dr.data() + ch * W, dvd.data(), lrow.data() + ch * W + d, n);
          }
        }
      }
      for (int64_t ch = 0; ch < C; ++ch) {
        scalar_t* gl = GL + ((b * C + ch) * H + h) * W;
        scalar_t* gr = GR + ((b * C + ch) * H + h) * W;
        for (int64_t w = 0; w < W; ++w) {
          gl[w] = static_cast<scalar_t>(dl[ch * W + w]);
          gr[w] = static_cast<scalar_t>(dr[ch * W + w]);
        }
      }
    }
  });
}

at::Tensor patch_volume_forward_cpu(const at::Tensor& left, const at::Tensor& right, const at::Tensor& weight,
                                    int64_t max_disp, int64_t num_groups) {
  check_patch_volume_inputs(left, right, weight, max_disp, num_groups);
  TORCH_CHECK(left.device().is_cpu(), "patch_volume (CPU kernel): inputs must be CPU tensors, got ", left.device());
  const auto w3 = patch_weight_3d(weight);
  const int64_t O = w3.size(0), J = max_disp / w3.size(2);
  auto out = empty_output({left.size(0), O, J, left.size(2), left.size(3)}, left.options());
  if (out.numel() == 0) return out;
  const auto l = left.contiguous(), r = right.contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "patch_volume_forward_cpu", [&] {
    const auto wt = w3.to(c10::CppTypeToScalarType<at::opmath_type<scalar_t>>::value).contiguous();
    patch_volume_forward_cpu_kernel<scalar_t>(l, r, wt, out, max_disp, num_groups);
  });
  return out;
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> patch_volume_backward_cpu(
    const at::Tensor& grad, const at::Tensor& left, const at::Tensor& right, const at::Tensor& weight,
    int64_t max_disp, int64_t num_groups) {
  check_patch_volume_inputs(left, right, weight, max_disp, num_groups);
  const auto w3 = patch_weight_3d(weight);
  const int64_t B = left.size(0), H = left.size(2), O = w3.size(0), k = w3.size(2);
  check_patch_volume_grad(grad, left, weight, max_disp);
  auto grad_left = empty_output(left.sizes(), left.options());
  auto grad_right = empty_output(right.sizes(), right.options());
  at::Tensor grad_weight;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(), "patch_volume_backward_cpu", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const auto wt = w3.to(c10::CppTypeToScalarType<acc_t>::value).contiguous();
    auto partials = at::zeros({B * H, O, num_groups, k}, wt.options());
    if (grad_left.numel() > 0)
      patch_volume_backward_cpu_kernel<scalar_t>(grad.contiguous(), left.contiguous(), right.contiguous(), wt,
                                                 grad_left, grad_right, partials, max_disp, num_groups);
    // Rows' partial weight gradients summed in row order: the same result for any thread count.
    auto total = at::zeros({O, num_groups, k}, wt.options());
    for (int64_t row = 0; row < B * H; ++row) total.add_(partials[row]);
    grad_weight = total.to(weight.scalar_type()).reshape(weight.sizes());
  });
  return {grad_left, grad_right, grad_weight};
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CPU, m) {
  m.impl("patch_volume", &patch_volume_forward_cpu);
  m.impl("patch_volume_backward", &patch_volume_backward_cpu);
}

}  // namespace igev_ext
