// geo_volume_lookup's front (docs/ops.md §4): the schemas of it and its backward, disparity-backward and
// accumulating ops, the output shape and preconditions, shared by the CPU and CUDA entries and by geometry_lookup,
// and the entries' host side after the checks (outputs, casts, the loop over the volumes), each taking the
// device's launch. Kernels: cpu/geo_volume_lookup_cpu.cpp, cuda/geo_volume_lookup_cuda.cu (device code:
// cuda/geometry_lookup_kernels.cuh); autograd and fake kernels: igev_ext/ops/geo_volume_lookup.py.
#pragma once

#include <ATen/core/Tensor.h>
#include <ATen/ops/zeros.h>
#include <c10/util/Exception.h>
#include <torch/library.h>

#include <array>
#include <cmath>
#include <string>
#include <vector>

#include "lookup.h"
#include "output_tensor.h"

namespace igev_ext {

// Its schemas, declared by cpu/geo_volume_lookup_cpu.cpp (compiled in every build).
inline void define_geo_volume_lookup_schemas(torch::Library& m) {
  // docs/ops.md §4: per volume [B, C, D, H, W], its `levels` pyramid (avg-pool 2 along D) sampled at
  // disp * scale / 2^l + t, t = -radius..radius -> [B, levels*C*(2r+1), H, W] fp32, channel (l*C + c)*T + t + r.
  m.def(
      "geo_volume_lookup(Tensor[] volumes, Tensor disp, float[] scales, int[] levels, int radius) -> Tensor[]");
  m.def(
      "geo_volume_lookup_backward(Tensor[] grads, Tensor[] volumes, Tensor disp, float[] scales, int[] levels, "
      "int radius) -> Tensor[]");
  // The gradients of several lookups (a training step's iterations; grads[k * len(grad_volumes) + i] the output
  // gradient of volume i's lookup at disps[k]) added in place to contiguous fp32 (fp64) buffers of the volumes'
  // shapes, iteration after iteration (each bin a lookup touched): summed without a full-size gradient per
  // iteration, each element written once.
  m.def(
      "geo_volume_lookup_backward_accumulate(Tensor(a!)[] grad_volumes, Tensor[] grads, Tensor[] disps, "
      "float[] scales, int[] levels, int radius) -> ()");
  // Gradients with respect to disp (the models detach disp; these serve the optional disp_grad=True).
  m.def(
      "geo_volume_lookup_disp_backward(Tensor[] grads, Tensor[] volumes, Tensor disp, float[] scales, int[] levels, "
      "int radius) -> Tensor");
}

// The lookup of volume [B, C, D, H, W] at `levels` levels: [B, levels * C * (2r+1), H, W], channel
// (l*C + c)*T + t + r.
inline std::array<int64_t, 4> geo_volume_lookup_shape(const at::Tensor& volume, int64_t levels, int64_t radius) {
  return {volume.size(0), levels * volume.size(1) * taps(radius), volume.size(3), volume.size(4)};
}

inline void check_geo_volumes(at::TensorList volumes, const at::Tensor& disp, at::ArrayRef<double> scales,
                              at::IntArrayRef levels, int64_t radius, const char* op = "geo_volume_lookup") {
  check_disp(disp, op);
  TORCH_CHECK_VALUE(!volumes.empty() && volumes.size() == scales.size() && volumes.size() == levels.size(), op,
                    ": volumes, scales and levels must be non-empty and of one length, got ", volumes.size(), ", ",
                    scales.size(), " and ", levels.size());
  check_radius(op, radius);
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    const std::string name = "volumes[" + std::to_string(i) + "]";
    TORCH_CHECK_VALUE(v.dim() == 5, op, ": ", name, " must be [B, C, D, H, W], got shape ", py(v));
    check_float_dtype(op, name, v);
    check_matches_disp(op, name, v, {v.size(0), v.size(3), v.size(4)}, disp);
    TORCH_CHECK_VALUE(std::isfinite(scales[i]), op, ": scales[", i, "] must be finite, got ", scales[i]);
    const int64_t count =
        check_levels(op, "levels[" + std::to_string(i) + "]", levels[i], v.size(2), name, pixels(disp));
    check_lookup_output(op, geo_volume_lookup_shape(v, count, radius), radius);
  }
}

// One output gradient per volume, each of its lookup's shape; `first`: grads[0]'s index in the op's own list.
inline void check_geo_volume_grads(const char* op, at::TensorList grads, at::TensorList volumes,
                                   at::IntArrayRef levels, int64_t radius, size_t first = 0) {
  TORCH_CHECK(grads.size() == volumes.size(), op, ": expected ", volumes.size(), " gradients, got ", grads.size());
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto expected = geo_volume_lookup_shape(volumes[i], levels[i], radius);
    TORCH_CHECK(grads[i].sizes() == at::IntArrayRef(expected), op, ": grads[", first + i, "] must have shape ",
                at::IntArrayRef(expected), ", got ", grads[i].sizes());
  }
}

// geo_volume_lookup_backward and _disp_backward: the volumes, and one output gradient per volume.
inline void check_geo_volume_backward(const char* op, at::TensorList grads, at::TensorList volumes,
                                      const at::Tensor& disp, at::ArrayRef<double> scales, at::IntArrayRef levels,
                                      int64_t radius) {
  check_geo_volumes(volumes, disp, scales, levels, radius);
  check_geo_volume_grads(op, grads, volumes, levels, radius);
}

// geo_volume_lookup_backward_accumulate: the buffers stand for the volumes, looked up at each of disps;
// grads[k * len(grad_volumes) + i] is lookup k's output gradient for buffer i.
inline void check_geo_volume_accumulation(at::TensorList grad_volumes, at::TensorList grads, at::TensorList disps,
                                          at::ArrayRef<double> scales, at::IntArrayRef levels, int64_t radius) {
  const char* op = "geo_volume_lookup_backward_accumulate";
  TORCH_CHECK_VALUE(!disps.empty(), op, ": disps must be non-empty");
  TORCH_CHECK_VALUE(grads.size() == disps.size() * grad_volumes.size(), op, ": expected len(disps) * "
                    "len(grad_volumes) = ", disps.size(), " * ", grad_volumes.size(), " gradients, got ", grads.size());
  for (size_t k = 0; k < disps.size(); ++k) {
    check_geo_volumes(grad_volumes, disps[k], scales, levels, radius, op);
    const size_t first = k * grad_volumes.size();
    check_geo_volume_grads(op, grads.slice(first, grad_volumes.size()), grad_volumes, levels, radius, first);
  }
  for (size_t i = 0; i < grad_volumes.size(); ++i) check_accumulation_buffer(op, grad_volumes[i], i);
}

// The forward's host side, shared by the devices: per volume an output in its lookup dtype and disp cast to it;
// `launch(v, x, scale, levels, out)` runs one volume's kernel, skipped for an empty output.
template <typename Launch>
std::vector<at::Tensor> geo_volume_lookup_forward_host(at::TensorList volumes, const at::Tensor& disp,
                                                       at::ArrayRef<double> scales, at::IntArrayRef levels,
                                                       int64_t radius, Launch&& launch) {
  std::vector<at::Tensor> outputs;
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    auto out = empty_output(geo_volume_lookup_shape(v, levels[i], radius), v.options().dtype(lookup_dtype(v)));
    outputs.push_back(out);
    if (out.numel() == 0) continue;
    const auto x = disp.to(lookup_dtype(v)).contiguous();
    launch(v, x, scales[i], levels[i], out);
  }
  return outputs;
}

// The volume gradients' host side, shared by the devices: per volume a gradient of its shape and dtype, its
// output gradient and disp cast to its lookup dtype; `launch(v, g, x, scale, levels, grad_volume)` runs one
// volume's kernel, skipped for an empty volume.
template <typename Launch>
std::vector<at::Tensor> geo_volume_lookup_backward_host(at::TensorList grads, at::TensorList volumes,
                                                        const at::Tensor& disp, at::ArrayRef<double> scales,
                                                        at::IntArrayRef levels, Launch&& launch) {
  std::vector<at::Tensor> grad_volumes;
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    auto grad_volume = empty_output(v.sizes(), v.options());
    grad_volumes.push_back(grad_volume);
    if (grad_volume.numel() == 0) continue;
    const auto g = grads[i].to(lookup_dtype(v)).contiguous();
    const auto x = disp.to(lookup_dtype(v)).contiguous();
    launch(v, g, x, scales[i], levels[i], grad_volume);
  }
  return grad_volumes;
}

// The disparity gradient's host side, shared by the devices: summed over the volumes in their one lookup dtype
// (fp64 and other volumes do not mix), from zero, returned in disp's dtype; `launch(g, v, x, scale, levels,
// grad_disp)` adds one volume's share, skipped for an empty volume.
template <typename Launch>
at::Tensor geo_volume_lookup_disp_backward_host(at::TensorList grads, at::TensorList volumes, const at::Tensor& disp,
                                                at::ArrayRef<double> scales, at::IntArrayRef levels, Launch&& launch) {
  const auto dtype = lookup_dtype(volumes[0]);
  auto grad_disp = at::zeros(disp.sizes(), disp.options().dtype(dtype));
  const auto x = disp.to(dtype).contiguous();
  for (size_t i = 0; i < volumes.size(); ++i) {
    const auto& v = volumes[i];
    if (v.numel() == 0) continue;
    TORCH_CHECK(lookup_dtype(v) == dtype, "geo_volume_lookup_disp_backward: mixing fp64 and other volumes");
    const auto g = grads[i].to(dtype).contiguous();
    launch(g, v, x, scales[i], levels[i], grad_disp);
  }
  return grad_disp.to(disp.scalar_type());
}

// geo_volume_lookup_backward_accumulate's host side, shared by the devices: per buffer, its lookups' output
// gradients and disparities cast to its dtype, in the lookups' order; `launch(gs, xs, scale, levels, grad_volume)`
// adds them all into one buffer, skipped for an empty one.
template <typename Launch>
void geo_volume_lookup_backward_accumulate_host(at::TensorList grad_volumes, at::TensorList grads,
                                                at::TensorList disps, at::ArrayRef<double> scales,
                                                at::IntArrayRef levels, Launch&& launch) {
  for (size_t i = 0; i < grad_volumes.size(); ++i) {
    auto grad_volume = grad_volumes[i];
    if (grad_volume.numel() == 0) continue;
    std::vector<at::Tensor> gs, xs;
    for (size_t k = 0; k < disps.size(); ++k) {
      gs.push_back(grads[k * grad_volumes.size() + i].to(grad_volume.scalar_type()).contiguous());
      xs.push_back(disps[k].to(grad_volume.scalar_type()).contiguous());
    }
    launch(gs, xs, scales[i], levels[i], grad_volume);
  }
}

}  // namespace igev_ext
