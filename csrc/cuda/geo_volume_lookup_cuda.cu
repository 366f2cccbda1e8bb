// geo_volume_lookup on CUDA (docs/ops.md §4): the host entries (checks, guard, stream, dispatch and launch)
// of its kernels in geometry_lookup_kernels.cuh; the loops over the volumes are geo_volume_lookup.h's.
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include <vector>

#include "../geo_volume_lookup.h"
#include "dynamic_shared_opt_in.h"
#include "geometry_lookup_kernels.cuh"
#include "grid_stride.cuh"
#include "lookup_iterations.cuh"

namespace igev_ext {
namespace {

inline VolumeStrides volume_strides(const at::Tensor& v) {
  return {v.stride(0), v.stride(1), v.stride(2), v.stride(3), v.stride(4)};
}

inline VolumeShape volume_shape(const at::Tensor& v) { return {v.size(0), v.size(1), v.size(2), v.size(3), v.size(4)}; }

// The volume gradient's launch: the line walk where a line fits (volume_line_walk_fits) and the device has the shared
// memory for it, else the chunk walk.
template <typename out_t, typename acc_t, bool kAccumulate>
void launch_volume_backward(const LookupIterations<acc_t>& lookups, const VolumeShape& shape, acc_t scale,
                            int64_t levels, int64_t radius, out_t* grad_volume, cudaStream_t stream) {
  const int64_t bytes = volume_line_shared_bytes<acc_t>(shape.D, levels, radius);
  if (volume_line_walk_fits<acc_t>(shape.D, levels, radius) && bytes <= device_dynamic_shared_limit()) {
    const auto kernel = geo_volume_lookup_backward_line_cuda_kernel<out_t, acc_t, kAccumulate>;
    opt_in_dynamic_shared(kernel, bytes);
    kernel<<<volume_line_backward_grid(shape), kLineThreads, bytes, stream>>>(lookups, shape, scale, levels, radius,
                                                                             grad_volume);
  } else {
    geo_volume_lookup_backward_cuda_kernel<out_t, acc_t, kAccumulate>
        <<<volume_backward_grid(shape), kElementThreads, 0, stream>>>(lookups, shape, scale, levels, radius,
                                                                      grad_volume);
  }
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

std::vector<at::Tensor> geo_volume_lookup_forward_cuda(at::TensorList volumes, const at::Tensor& disp,
                                                       at::ArrayRef<double> scales, at::IntArrayRef levels,
                                                       int64_t radius) {
  check_geo_volumes(volumes, disp, scales, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return geo_volume_lookup_forward_host(
      volumes, disp, scales, levels, radius,
      [&](const at::Tensor& v, const at::Tensor& x, double scale, int64_t level_count, at::Tensor& out) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "geo_volume_lookup_forward_cuda",
                                        [&] {
          using acc_t = at::opmath_type<scalar_t>;
          geo_volume_lookup_forward_cuda_kernel<scalar_t, acc_t>
              <<<volume_forward_grid(volume_shape(v)), kElementThreads, 0, stream>>>(
                  v.const_data_ptr<scalar_t>(), volume_strides(v), volume_shape(v), x.const_data_ptr<acc_t>(),
                  static_cast<acc_t>(scale), level_count, radius, out.mutable_data_ptr<acc_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

std::vector<at::Tensor> geo_volume_lookup_backward_cuda(at::TensorList grads, at::TensorList volumes,
                                                        const at::Tensor& disp, at::ArrayRef<double> scales,
                                                        at::IntArrayRef levels, int64_t radius) {
  check_geo_volume_backward("geo_volume_lookup_backward", grads, volumes, disp, scales, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return geo_volume_lookup_backward_host(
      grads, volumes, disp, scales, levels,
      [&](const at::Tensor& v, const at::Tensor& g, const at::Tensor& x, double scale, int64_t level_count,
          at::Tensor& grad_volume) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "geo_volume_lookup_backward_cuda",
                                        [&] {
          using acc_t = at::opmath_type<scalar_t>;
          LookupIterations<acc_t> lookup{{g.const_data_ptr<acc_t>()}, {x.const_data_ptr<acc_t>()}, 1};
          launch_volume_backward<scalar_t, acc_t, false>(lookup, volume_shape(v), static_cast<acc_t>(scale),
                                                         level_count, radius, grad_volume.mutable_data_ptr<scalar_t>(),
                                                         stream);
        });
      });
}

at::Tensor geo_volume_lookup_disp_backward_cuda(at::TensorList grads, at::TensorList volumes, const at::Tensor& disp,
                                                at::ArrayRef<double> scales, at::IntArrayRef levels, int64_t radius) {
  check_geo_volume_backward("geo_volume_lookup_disp_backward", grads, volumes, disp, scales, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disp.device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  return geo_volume_lookup_disp_backward_host(
      grads, volumes, disp, scales, levels,
      [&](const at::Tensor& g, const at::Tensor& v, const at::Tensor& x, double scale, int64_t level_count,
          at::Tensor& grad_disp) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(),
                                        "geo_volume_lookup_disp_backward_cuda", [&] {
          using acc_t = at::opmath_type<scalar_t>;
          geo_volume_lookup_disp_backward_cuda_kernel<scalar_t, acc_t>
              <<<element_blocks(x.numel()), kElementThreads, 0, stream>>>(
                  g.const_data_ptr<acc_t>(), v.const_data_ptr<scalar_t>(), volume_strides(v), volume_shape(v),
                  x.const_data_ptr<acc_t>(), static_cast<acc_t>(scale), level_count, radius,
                  grad_disp.mutable_data_ptr<acc_t>());
          C10_CUDA_KERNEL_LAUNCH_CHECK();
        });
      });
}

void geo_volume_lookup_backward_accumulate_cuda(at::TensorList grad_volumes, at::TensorList grads,
                                                at::TensorList disps, at::ArrayRef<double> scales,
                                                at::IntArrayRef levels, int64_t radius) {
  check_geo_volume_accumulation(grad_volumes, grads, disps, scales, levels, radius);
  const c10::cuda::CUDAGuard device_guard(disps[0].device());
  cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  geo_volume_lookup_backward_accumulate_host(
      grad_volumes, grads, disps, scales, levels,
      [&](const std::vector<at::Tensor>& gs, const std::vector<at::Tensor>& xs, double scale, int64_t level_count,
          at::Tensor& grad_volume) {
        AT_DISPATCH_FLOATING_TYPES(grad_volume.scalar_type(), "geo_volume_lookup_backward_accumulate_cuda", [&] {
          const auto shape = volume_shape(grad_volume);
          // a launch per kMaxLookupIterations lookups, each adding to the sums of the launches before it
          for (size_t first = 0; first < gs.size(); first += kMaxLookupIterations) {
            const auto lookups = lookup_iterations<scalar_t>(gs, xs, first);
            launch_volume_backward<scalar_t, scalar_t, true>(lookups, shape, static_cast<scalar_t>(scale), level_count,
                                                             radius, grad_volume.mutable_data_ptr<scalar_t>(), stream);
          }
        });
      });
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("geo_volume_lookup", &geo_volume_lookup_forward_cuda);
  m.impl("geo_volume_lookup_backward", &geo_volume_lookup_backward_cuda);
  m.impl("geo_volume_lookup_backward_accumulate", &geo_volume_lookup_backward_accumulate_cuda);
  m.impl("geo_volume_lookup_disp_backward", &geo_volume_lookup_disp_backward_cuda);
}

}  // namespace igev_ext
