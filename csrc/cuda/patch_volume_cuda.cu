// Adaptive patch-matching volume on CUDA (docs/ops.md §2):
//   out[b,o,j,h,w] = sum_{c<G} sum_{t<k} W[o,c,t] * V[b,c,k*j+t,h,w],
// with V the group-wise correlation volume of max_disp = k * J bins, recomputed
// from the features wherever it is needed and never stored.
//
// Patch sizes dividing 8 (k = 1, 2, 4, 8: IGEV++'s 2 and 4) take the tiled path:
// a block per (b, h, 64-pixel strip) computes 64-disparity correlation tiles
// (correlation_tile.cuh) group by group, and since each thread's 8 disparities
// hold whole patches it folds them with the weights (forward) or with the output
// gradient (weight gradient) in registers. Other k take the direct path: a thread
// per output pixel summing the correlation from global memory.
// Backward: dL, dR by the shared gathers (correlation_gather.cuh), with gV
// formed on the fly as sum_o W[o,c,d%k] * gOut[o][d/k]; dW by per-block partials
// of a fixed-order reduction, then summed over blocks by at::sum (deterministic).
// multi_range_volumes: the slice is the gwc forward, each patch range the patch
// forward; its backward forms V's gradient of every output at once, in chunks of
// image rows, and gathers each chunk's feature-gradient rows from it.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <ATen/ops/empty.h>
#include <ATen/core/dispatch/Dispatcher.h>
#include <ATen/ops/zeros_like.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include <algorithm>
#include <type_traits>

#include "../multi_range_volumes.h"
#include "../output_tensor.h"
#include "../patch_volume.h"
#include "correlation_gather_launch.cuh"
#include "grid_check.h"
#include "patch_volume_kernels.cuh"
#include "staging.cuh"

namespace igev_ext {
namespace {

// The weight gradient where no output gradient reaches the weight (or the features are empty).
at::Tensor zero_weight_grad(const at::Tensor& weight) {
  return at::zeros_like(weight, weight.options().memory_format(at::MemoryFormat::Contiguous));
}

// out[b, o, j, h, w] of one patch range (checked inputs, wt [O, G, k] in acc_t, l and r contiguous).
template <typename scalar_t, typename acc_t>
void launch_patch_volume_forward(const at::Tensor& l, const at::Tensor& r, const at::Tensor& wt, at::Tensor& out,
                                 int64_t max_disp, int64_t num_groups, cudaStream_t stream) {
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  const int64_t O = wt.size(0), k = wt.size(2), J = max_disp / k;
  const bool vector = W % 4 == 0 && aligned4(l.const_data_ptr(), l.element_size()) &&
                      aligned4(r.const_data_ptr(), r.element_size()) &&
                      aligned4(out.const_data_ptr(), out.element_size());
  const PatchVolumeForwardParams<scalar_t, acc_t> params{
      l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(), wt.const_data_ptr<acc_t>(),
      out.mutable_data_ptr<scalar_t>(), C, H, W, num_groups, O, J, k, acc_t(1) / static_cast<acc_t>(C / num_groups),
      vector};
  const bool tiled = dispatch_tiled_patch_size(k, [&](auto patch) {
    constexpr int K = decltype(patch)::value;
    const TileGrid grid = patch_forward_tiled_grid<K>(B, H, O, W);
    check_cuda_grid(grid, "patch_volume");
    patch_volume_forward_tiled_cuda_kernel<scalar_t, acc_t, K><<<grid.dims(), kTileThreads, 0, stream>>>(params);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  if (tiled) return;
  const TileGrid grid = patch_forward_direct_grid(B, H, O, W, J);
  check_cuda_grid(grid, "patch_volume");
  patch_volume_forward_cuda_kernel<scalar_t, acc_t><<<grid.dims(), kForwardThreads, 0, stream>>>(params);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

// dW of one patch range, in the weight's dtype and shape: per-block partials of a fixed-order
// reduction, summed over blocks by at::sum (g, l, r contiguous; wt [O, G, k] in acc_t).
template <typename scalar_t, typename acc_t>
at::Tensor patch_volume_weight_grad(const at::Tensor& g, const at::Tensor& l, const at::Tensor& r,
                                    const at::Tensor& wt, const at::Tensor& weight, int64_t max_disp,
                                    int64_t num_groups, cudaStream_t stream) {
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  const int64_t O = wt.size(0), k = wt.size(2), J = max_disp / k;
  const bool vector = W % 4 == 0 && aligned4(g.const_data_ptr(), g.element_size()) &&
                      aligned4(l.const_data_ptr(), l.element_size()) && aligned4(r.const_data_ptr(), r.element_size());
  // The partials [blocks, O, G, k] of the path's grid, and the kernel's arguments with them.
  at::Tensor partials;
  const auto params_for = [&](const WeightGradGrid& grid) {
    partials = at::empty({grid.partial_blocks, O, num_groups, k}, wt.options());
    return PatchWeightGradParams<scalar_t, acc_t>{
        g.const_data_ptr<scalar_t>(), l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(),
        partials.mutable_data_ptr<acc_t>(), C, H, W, num_groups, O, J, k,
        acc_t(1) / static_cast<acc_t>(C / num_groups), vector};
  };
  const bool tiled = dispatch_tiled_patch_size(k, [&](auto patch) {
    constexpr int K = decltype(patch)::value;
    const WeightGradGrid grid = patch_weight_grad_tiled_grid(B, H, W, num_groups);
    check_cuda_grid(grid.grid, "patch_volume_backward");
    patch_volume_weight_grad_tiled_cuda_kernel<scalar_t, acc_t, K>
        <<<grid.grid.dims(), kTileThreads, 0, stream>>>(params_for(grid));
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  });
  if (!tiled) {
    const WeightGradGrid grid = patch_weight_grad_direct_grid(B, H);
    check_cuda_grid(grid.grid, "patch_volume_backward");
    patch_volume_weight_grad_cuda_kernel<scalar_t, acc_t>
        <<<grid.grid.dims(), kWeightGradThreads, 0, stream>>>(params_for(grid));
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  }
  return partials.sum(0).to(weight.scalar_type()).reshape(weight.sizes());
}

at::Tensor patch_volume_forward_cuda(const at::Tensor& left, const at::Tensor& right, const at::Tensor& weight,
                                     int64_t max_disp, int64_t num_groups) {
  check_patch_volume_inputs(left, right, weight, max_disp, num_groups);
  TORCH_CHECK(left.is_cuda(), "patch_volume (CUDA kernel): inputs must be CUDA tensors, got ", left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return feature_volume_forward_host(
      patch_volume_shape(left, weight, max_disp), left, right,
      [&](const at::Tensor& l, const at::Tensor& r, at::Tensor& out) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "patch_volume_forward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          const auto wt = accumulation_weight<acc_t>(weight);
          launch_patch_volume_forward<scalar_t, acc_t>(l, r, wt, out, max_disp, num_groups, stream);
        });
      });
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> patch_volume_backward_cuda(
    const at::Tensor& grad, const at::Tensor& left, const at::Tensor& right, const at::Tensor& weight,
    int64_t max_disp, int64_t num_groups) {
  check_patch_volume_inputs(left, right, weight, max_disp, num_groups);
  check_patch_volume_grad(grad, left, weight, max_disp);
  TORCH_CHECK(left.is_cuda(), "patch_volume_backward (CUDA kernel): inputs must be CUDA tensors, got ",
              left.device());
  const c10::cuda::CUDAGuard device_guard(left.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  const auto w3 = patch_weight_3d(weight);
  const int64_t H = left.size(2), W = left.size(3), O = w3.size(0), k = w3.size(2), J = max_disp / k;
  auto grad_left = empty_output(left.sizes(), left.options());
  auto grad_right = empty_output(right.sizes(), right.options());
  at::Tensor grad_weight;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(), "patch_volume_backward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const auto wt = accumulation_weight<acc_t>(weight);
    if (grad_left.numel() == 0) {
      grad_weight = zero_weight_grad(weight);
      return;
    }
    const auto g = grad.contiguous(), l = left.contiguous(), r = right.contiguous();
    const bool grad_vector = W % 4 == 0 && aligned4(g.const_data_ptr(), g.element_size());
    const auto gather = [&](auto rows) {
      const PatchVolumeGradient<scalar_t, acc_t, decltype(rows)::value> gradient{
          g.const_data_ptr<scalar_t>(), wt.const_data_ptr<acc_t>(), O, num_groups, J, k, H, max_disp, grad_vector};
      launch_correlation_gather<scalar_t, acc_t>(gradient, l, r, grad_left, grad_right, num_groups, stream,
                                                 "patch_volume_backward");
    };
    if (!dispatch_tiled_patch_size(k, gather)) gather(std::integral_constant<int, 1>{});
    grad_weight = patch_volume_weight_grad<scalar_t, acc_t>(g, l, r, wt, weight, max_disp, num_groups, stream);
  });
  return {grad_left, grad_right, grad_weight};
}

// The slice is the gwc_volume op's own kernel; each patch range the patch_volume forward's.
std::vector<at::Tensor> multi_range_volumes_forward_cuda(const at::Tensor& left, const at::Tensor& right,
                                                         at::TensorList weights, at::IntArrayRef ranges,
                                                         int64_t num_groups) {
  check_multi_range_inputs(left, right, weights, ranges, num_groups);
  TORCH_CHECK(left.is_cuda(), "multi_range_volumes (CUDA kernel): inputs must be CUDA tensors, got ", left.device());
  TORCH_CHECK(ranges.size() <= kMaxRanges, "multi_range_volumes (CUDA kernel): at most ", kMaxRanges,
              " ranges, got ", ranges);
  const c10::cuda::CUDAGuard device_guard(left.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  static const auto gwc_volume = c10::Dispatcher::singleton()
                                     .findSchemaOrThrow("igev_ext::gwc_volume", "")
                                     .typed<at::Tensor(const at::Tensor&, const at::Tensor&, int64_t, int64_t)>();
  const auto l = left.contiguous(), r = right.contiguous();
  std::vector<at::Tensor> outputs{gwc_volume.call(l, r, ranges[0], num_groups)};
  for (size_t i = 1; i < ranges.size(); ++i)
    outputs.push_back(empty_output(multi_range_volume_shape(l, weights, ranges, num_groups, i), l.options()));
  if (outputs[0].numel() == 0) return outputs;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, l.scalar_type(), "multi_range_volumes_forward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const auto wts = accumulation_weights<acc_t>(weights);
    for (size_t i = 0; i < wts.size(); ++i)
      launch_patch_volume_forward<scalar_t, acc_t>(l, r, wts[i], outputs[i + 1], ranges[i + 1], num_groups, stream);
  });
  return outputs;
}

// The feature gradients from V's gradient formed chunk by chunk from every output's gradient at once; the
// weight gradients per patch range.
std::tuple<at::Tensor, at::Tensor, std::vector<at::Tensor>> multi_range_volumes_backward_cuda(
    const c10::List<std::optional<at::Tensor>>& grads, const at::Tensor& left, const at::Tensor& right,
    at::TensorList weights, at::IntArrayRef ranges, int64_t num_groups) {
  check_multi_range_inputs(left, right, weights, ranges, num_groups);
  const auto grad_list = check_multi_range_grads(grads, left, weights, ranges, num_groups);
  TORCH_CHECK(left.is_cuda(), "multi_range_volumes_backward (CUDA kernel): inputs must be CUDA tensors, got ",
              left.device());
  TORCH_CHECK(ranges.size() <= kMaxRanges, "multi_range_volumes_backward (CUDA kernel): at most ", kMaxRanges,
              " ranges, got ", ranges);
  const c10::cuda::CUDAGuard device_guard(left.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  auto grad_left = empty_output(left.sizes(), left.options());
  auto grad_right = empty_output(right.sizes(), right.options());
  std::vector<at::Tensor> grad_weights;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, left.scalar_type(), "multi_range_volumes_backward_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    const auto wts = accumulation_weights<acc_t>(weights);
    std::vector<at::Tensor> g;
    for (const auto& grad : grad_list) g.push_back(grad.defined() ? grad.contiguous() : grad);
    if (grad_left.numel() == 0) {
      for (const auto& weight : weights)
        grad_weights.push_back(zero_weight_grad(weight));
      return;
    }
    const auto l = left.contiguous(), r = right.contiguous();
    const int64_t B = l.size(0), H = l.size(2), W = l.size(3);
    MultiRangeGradients<scalar_t, acc_t> spec{};
    spec.count = static_cast<int>(ranges.size()), spec.G = num_groups, spec.J = ranges[0];
    bool vector = W % 4 == 0;
    for (size_t i = 0; i < ranges.size(); ++i) {
      const scalar_t* grad = g[i].defined() ? g[i].const_data_ptr<scalar_t>() : nullptr;
      if (grad != nullptr) vector = vector && aligned4(grad, g[i].element_size());
      spec.ranges[i] = i == 0 ? RangeGradient<scalar_t, acc_t>{grad, nullptr, num_groups, 1}
                              : RangeGradient<scalar_t, acc_t>{grad, wts[i - 1].const_data_ptr<acc_t>(),
                                                               wts[i - 1].size(0), wts[i - 1].size(2)};
    }
    // V's gradient in chunks of image rows (in the accumulation dtype, 1/kChunkFraction of V's rows, at least
    // one), each chunk's rows of the feature gradients gathered from it.
    const auto acc_options = l.options().dtype(c10::CppTypeToScalarType<acc_t>::value);
    const int64_t bins = std::min(ranges.back(), W);
    const int64_t chunk_rows = multi_range_chunk_rows(H);
    auto chunk = at::empty({B, num_groups, bins, chunk_rows, W}, acc_options);
    for (int64_t h0 = 0; h0 < H; h0 += chunk_rows) {
      const int64_t rows = std::min(chunk_rows, H - h0);
      const TileGrid grid = multi_range_gradient_grid(B, rows, num_groups, W, bins);
      check_cuda_grid(grid, "multi_range_volumes_backward");
      multi_range_volume_gradient_cuda_kernel<scalar_t, acc_t><<<grid.dims(), kChunkThreads, 0, stream>>>(
          spec, chunk.mutable_data_ptr<acc_t>(), h0, rows, chunk_rows, bins, H, W, vector);
      C10_CUDA_KERNEL_LAUNCH_CHECK();
      const VolumeGradientRows<acc_t> gradient{chunk.const_data_ptr<acc_t>(), num_groups, bins, h0, chunk_rows,
                                               W % 4 == 0};
      launch_correlation_gather<scalar_t, acc_t>(gradient, l, r, grad_left, grad_right, num_groups, stream,
                                                 "multi_range_volumes_backward", h0, rows);
    }
    for (size_t i = 0; i < weights.size(); ++i)
      grad_weights.push_back(
          g[i + 1].defined()
              ? patch_volume_weight_grad<scalar_t, acc_t>(g[i + 1], l, r, wts[i], weights[i], ranges[i + 1],
                                                          num_groups, stream)
              : zero_weight_grad(weights[i]));
  });
  return {grad_left, grad_right, grad_weights};
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("patch_volume", &patch_volume_forward_cuda);
  m.impl("patch_volume_backward", &patch_volume_backward_cuda);
  m.impl("multi_range_volumes", &multi_range_volumes_forward_cuda);
  m.impl("multi_range_volumes_backward", &multi_range_volumes_backward_cuda);
}

}  // namespace igev_ext
