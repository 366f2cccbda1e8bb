// Adaptive patch-matching volume on the CPU (docs/ops.md §2):
//   out[b,o,j,h,w] = sum_{c<G} sum_{t<k} W[o,c,t] * V[b,c,k*j+t,h,w],
// V the group-wise correlation volume of max_disp = k * J bins, which is never
// stored: each row (b, h) recomputes its V lines from the features, in the
// forward and in the backward (docs/ops.md §2: the fused volume op).
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../multi_range_volumes.h"
#include "../output_tensor.h"
#include "../patch_volume.h"
#include "row_buffers.h"
#include "vectorized_loops.h"

namespace igev_ext {
namespace {

// One output of the multi-range kernels: J bins of patch size k over V's first k*J bins, folded with
// weight [O, G, k] (acc_t, contiguous), or the plain slice V[:, :, :J] when weight is null (O = G, k = 1).
template <typename scalar_t>
struct PatchRange {
  const at::opmath_type<scalar_t>* weight;
  int64_t O, k, J;
  scalar_t* out;         // forward: [B, O, J, H, W]
  const scalar_t* grad;  // backward: its gradient, or null (no gradient reached this output)
  at::opmath_type<scalar_t>* weight_partials;  // backward: [B*H, O, G, k], zero-initialised
  int64_t bins() const { return k * J; }
};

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
int64_t max_bins(const std::vector<PatchRange<scalar_t>>& ranges) {
  int64_t bins = 0;
  for (const auto& range : ranges) bins = std::max(bins, range.bins());
  return bins;
}

// Each row (b, h) computes every correlation line V[c][d][:] once, for the largest range, and adds it to
// every output whose range covers d: the lines of the smaller ranges are the first bins of the same V.
template <typename scalar_t>
void multi_range_volumes_forward_cpu_kernel(const at::Tensor& left, const at::Tensor& right,
                                            const std::vector<PatchRange<scalar_t>>& ranges, int64_t num_groups) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3);
  const int64_t G = num_groups, Cg = C / G, R = static_cast<int64_t>(ranges.size());
  const int64_t Dv = std::min(max_bins(ranges), W);  // bins d >= W are all zero
  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(Cg);
  const scalar_t* L = left.const_data_ptr<scalar_t>();
  const scalar_t* Rt = right.const_data_ptr<scalar_t>();

  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> lrow(C * W), rrow(C * W), vd(W);
    std::vector<std::vector<acc_t>> acc(R);  // acc[r][(o*J + j)*W + w]
    for (int64_t r = 0; r < R; ++r) acc[r].resize(ranges[r].O * ranges[r].J * W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      cpu::load_rows(lrow.data(), L + (b * C * H + h) * W, C, H * W, W);  // (b, c, h, :)
      cpu::load_rows(rrow.data(), Rt + (b * C * H + h) * W, C, H * W, W);
      for (auto& a : acc) std::fill(a.begin(), a.end(), acc_t(0));
      for (int64_t c = 0; c < G; ++c) {
        for (int64_t d = 0; d < Dv; ++d) {
          correlation_line(vd.data(), lrow.data(), rrow.data(), c, Cg, W, d, inv_cg);
          for (int64_t r = 0; r < R; ++r) {
            const auto& range = ranges[r];
            if (d >= range.bins()) continue;
            const int64_t j = d / range.k, t = d % range.k;
            if (range.weight == nullptr) {  // the slice: line (c, d) is V's own
              std::copy(vd.data(), vd.data() + W - d, acc[r].data() + (c * range.J + d) * W + d);
              continue;
            }
            for (int64_t o = 0; o < range.O; ++o)
              cpu::scale_accumulate(acc[r].data() + (o * range.J + j) * W + d, range.weight[(o * G + c) * range.k + t],
                                    vd.data(), W - d);
          }
        }
      }
      for (int64_t r = 0; r < R; ++r)  // out[b, o, j, h, :] for (o, j) = (oj / J, oj % J)
        cpu::store_rows(ranges[r].out + (b * ranges[r].O * ranges[r].J * H + h) * W, acc[r].data(),
                        ranges[r].O * ranges[r].J, H * W, W);
    }
  });
}

// Per row (b, h) and line (c, d): dV[c][d][:] gathers every output's gradient that reads the line, then
// feeds dL and dR once; the weight gradients dot the same line with each output's gradient.
template <typename scalar_t>
void multi_range_volumes_backward_cpu_kernel(const at::Tensor& left, const at::Tensor& right,
                                             const std::vector<PatchRange<scalar_t>>& ranges, at::Tensor& grad_left,
                                             at::Tensor& grad_right, int64_t num_groups) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t B = left.size(0), C = left.size(1), H = left.size(2), W = left.size(3);
  const int64_t G = num_groups, Cg = C / G, R = static_cast<int64_t>(ranges.size());
  const int64_t Dv = std::min(max_bins(ranges), W);
  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(Cg);
  const scalar_t* L = left.const_data_ptr<scalar_t>();
  const scalar_t* Rt = right.const_data_ptr<scalar_t>();
  scalar_t* GL = grad_left.mutable_data_ptr<scalar_t>();
  scalar_t* GR = grad_right.mutable_data_ptr<scalar_t>();

  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc_t> lrow(C * W), rrow(C * W), dl(C * W), dr(C * W), vd(W), dvd(W);
    std::vector<std::vector<acc_t>> grow(R);  // grow[r][(o*J + j)*W + w]
    for (int64_t r = 0; r < R; ++r)
      if (ranges[r].grad != nullptr) grow[r].resize(ranges[r].O * ranges[r].J * W);
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t b = bh / H, h = bh % H;
      cpu::load_rows(lrow.data(), L + (b * C * H + h) * W, C, H * W, W);
      cpu::load_rows(rrow.data(), Rt + (b * C * H + h) * W, C, H * W, W);
      for (int64_t r = 0; r < R; ++r)
        if (ranges[r].grad != nullptr)  // (b, o, j, h, :)
          cpu::load_rows(grow[r].data(), ranges[r].grad + (b * ranges[r].O * ranges[r].J * H + h) * W,
                         ranges[r].O * ranges[r].J, H * W, W);
      std::fill(dl.begin(), dl.end(), acc_t(0));
      std::fill(dr.begin(), dr.end(), acc_t(0));
      for (int64_t c = 0; c < G; ++c) {
        for (int64_t d = 0; d < Dv; ++d) {
          const int64_t n = W - d;
          bool line_needed = false, any_gradient = false;  // V's line for a weight gradient; dV not all zero
          for (const auto& range : ranges)
            if (range.grad != nullptr && d < range.bins()) {
              any_gradient = true;
              line_needed = line_needed || range.weight != nullptr;
            }
          if (!any_gradient) continue;
          if (line_needed) correlation_line(vd.data(), lrow.data(), rrow.data(), c, Cg, W, d, inv_cg);
          // dV[c][d][d + i], pre-scaled by the mean's 1/Cg: the slice's own gradient line plus
          // sum_o W[o,c,t] * gY[o][j][d + i] of every patch range.
          std::fill(dvd.begin(), dvd.begin() + n, acc_t(0));
          for (int64_t r = 0; r < R; ++r) {
            const auto& range = ranges[r];
            if (range.grad == nullptr || d >= range.bins()) continue;
            const int64_t j = d / range.k, t = d % range.k;
            if (range.weight == nullptr) {
              cpu::scale_accumulate(dvd.data(), inv_cg, grow[r].data() + (c * range.J + d) * W + d, n);
              continue;
            }
            acc_t* dw = range.weight_partials + bh * range.O * G * range.k;
            for (int64_t o = 0; o < range.O; ++o) {
              const acc_t* gline = grow[r].data() + (o * range.J + j) * W + d;
              dw[(o * G + c) * range.k + t] += cpu::dot(gline, vd.data(), n);
              cpu::scale_accumulate(dvd.data(), range.weight[(o * G + c) * range.k + t] * inv_cg, gline, n);
            }
          }
          for (int64_t ch = c * Cg; ch < (c + 1) * Cg; ++ch) {
            cpu::multiply_accumulate(dl.data() + ch * W + d, dvd.data(), rrow.data() + ch * W, n);
            cpu::multiply_accumulate(dr.data() + ch * W, dvd.data(), lrow.data() + ch * W + d, n);
          }
        }
      }
      cpu::store_rows(GL + (b * C * H + h) * W, dl.data(), C, H * W, W);  // (b, ch, h, :)
      cpu::store_rows(GR + (b * C * H + h) * W, dr.data(), C, H * W, W);
    }
  });
}

// The ranges of a multi_range_volumes call: the slice of ranges[0] bins, then one patch range per weight.
template <typename scalar_t>
std::vector<PatchRange<scalar_t>> patch_ranges(const std::vector<at::Tensor>& weights, at::IntArrayRef ranges,
                                               int64_t num_groups) {
  std::vector<PatchRange<scalar_t>> out;
  const int64_t J = ranges[0];
  out.push_back({nullptr, num_groups, 1, J, nullptr, nullptr, nullptr});
  for (size_t i = 0; i < weights.size(); ++i)
    out.push_back({weights[i].const_data_ptr<at::opmath_type<scalar_t>>(), weights[i].size(0), weights[i].size(2),
                   J, nullptr, nullptr, nullptr});
  return out;
}

// Rows' partial weight gradients summed in row order: the same result for any thread count.
at::Tensor sum_weight_partials(const at::Tensor& partials, const at::Tensor& weight) {
  auto total = at::zeros(partials.sizes().slice(1), partials.options());
  for (int64_t row = 0; row < partials.size(0); ++row) total.add_(partials[row]);
  return total.to(weight.scalar_type()).reshape(weight.sizes());
}

std::vector<at::Tensor> multi_range_volumes_forward_cpu(const at::Tensor& left, const at::Tensor& right,
                                                        at::TensorList weights, at::IntArrayRef ranges,
                                                        int64_t num_groups) {
  check_multi_range_inputs(left, right, weights, ranges, num_groups);
  TORCH_CHECK(left.device().is_cpu(), "multi_range_volumes (CPU kernel): inputs must be CPU tensors, got ",
              left.device());
  std::vector<at::Tensor> outputs;
  for (size_t i = 0; i < ranges.size(); ++i)
    outputs.push_back(empty_output(multi_range_volume_shape(left, weights, ranges, num_groups, i), left.options()));
  if (outputs[0].numel() == 0) return outputs;
  const auto l = left.contiguous(), r = right.contiguous();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "multi_range_volumes_forward_cpu", [&] {
    const auto wts = accumulation_weights<at::opmath_type<scalar_t>>(weights);
    auto specs = patch_ranges<scalar_t>(wts, ranges, num_groups);
    for (size_t i = 0; i < specs.size(); ++i) specs[i].out = outputs[i].mutable_data_ptr<scalar_t>();
    multi_range_volumes_forward_cpu_kernel<scalar_t>(l, r, specs, num_groups);
  });
  return outputs;
}

std::tuple<at::Tensor, at::Tensor, std::vector<at::Tensor>> multi_range_volumes_backward_cpu(
    const c10::List<std::optional<at::Tensor>>& grads, const at::Tensor& left, const at::Tensor& right,
    at::TensorList weights, at::IntArrayRef ranges, int64_t num_groups) {
  check_multi_range_inputs(left, right, weights, ranges, num_groups);
  const auto grad_list = check_multi_range_grads(grads, left, weights, ranges, num_groups);
  auto grad_left = empty_output(left.sizes(), left.options());
  auto grad_right = empty_output(right.sizes(), right.options());
  std::vector<at::Tensor> grad_weights;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(), "multi_range_volumes_backward_cpu", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const auto wts = accumulation_weights<acc_t>(weights);
    auto specs = patch_ranges<scalar_t>(wts, ranges, num_groups);
    const int64_t rows = left.size(0) * left.size(2);
    std::vector<at::Tensor> partials, contiguous_grads;
    for (size_t i = 0; i < specs.size(); ++i) {
      if (grad_list[i].defined()) {
        contiguous_grads.push_back(grad_list[i].contiguous());
        specs[i].grad = contiguous_grads.back().const_data_ptr<scalar_t>();
      }
      if (i == 0) continue;
      partials.push_back(at::zeros({rows, specs[i].O, num_groups, specs[i].k}, wts[i - 1].options()));
      specs[i].weight_partials = partials.back().mutable_data_ptr<acc_t>();
    }
    if (grad_left.numel() > 0)
      multi_range_volumes_backward_cpu_kernel<scalar_t>(left.contiguous(), right.contiguous(), specs, grad_left,
                                                        grad_right, num_groups);
    for (size_t i = 0; i < weights.size(); ++i) grad_weights.push_back(sum_weight_partials(partials[i], weights[i]));
  });
  return {grad_left, grad_right, grad_weights};
}

at::Tensor patch_volume_forward_cpu(const at::Tensor& left, const at::Tensor& right, const at::Tensor& weight,
                                    int64_t max_disp, int64_t num_groups) {
  check_patch_volume_inputs(left, right, weight, max_disp, num_groups);
  TORCH_CHECK(left.device().is_cpu(), "patch_volume (CPU kernel): inputs must be CPU tensors, got ", left.device());
  return feature_volume_forward_host(
      patch_volume_shape(left, weight, max_disp), left, right,
      [&](const at::Tensor& l, const at::Tensor& r, at::Tensor& out) {
        const auto w3 = patch_weight_3d(weight);
        const int64_t O = w3.size(0), J = max_disp / w3.size(2);
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "patch_volume_forward_cpu", [&] {
          const auto wt = accumulation_weight<at::opmath_type<scalar_t>>(weight);
          const std::vector<PatchRange<scalar_t>> specs{{wt.const_data_ptr<at::opmath_type<scalar_t>>(), O,
                                                         w3.size(2), J, out.mutable_data_ptr<scalar_t>(), nullptr,
                                                         nullptr}};
          multi_range_volumes_forward_cpu_kernel<scalar_t>(l, r, specs, num_groups);
        });
      });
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
    const auto wt = accumulation_weight<acc_t>(weight);
    auto partials = at::zeros({B * H, O, num_groups, k}, wt.options());
    const auto g = grad.contiguous();
    const std::vector<PatchRange<scalar_t>> specs{{wt.const_data_ptr<acc_t>(), O, k, max_disp / k, nullptr,
                                                   g.const_data_ptr<scalar_t>(), partials.mutable_data_ptr<acc_t>()}};
    if (grad_left.numel() > 0)
      multi_range_volumes_backward_cpu_kernel<scalar_t>(left.contiguous(), right.contiguous(), specs, grad_left,
                                                        grad_right, num_groups);
    grad_weight = sum_weight_partials(partials, weight);
  });
  return {grad_left, grad_right, grad_weight};
}

}  // namespace

TORCH_LIBRARY_FRAGMENT(igev_ext, m) {
  define_patch_volume_schemas(m);
  define_multi_range_volumes_schemas(m);
}

TORCH_LIBRARY_IMPL(igev_ext, CPU, m) {
  m.impl("patch_volume", &patch_volume_forward_cpu);
  m.impl("patch_volume_backward", &patch_volume_backward_cpu);
  m.impl("multi_range_volumes", &multi_range_volumes_forward_cpu);
  m.impl("multi_range_volumes_backward", &multi_range_volumes_backward_cpu);
}

}  // namespace igev_ext
