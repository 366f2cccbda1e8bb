// geometry_lookup: everything one GRU iteration looks up (docs/ops.md §4), as one dispatcher call. Its
// front: its schemas, its checks and its one kernel for both devices.
//
// It composes the lookup ops' kernels on either device, calling them through the dispatcher below
// autograd: the fused op carries its own autograd (igev_ext/ops/geometry_lookup.py), so an iteration pays
// one Python autograd step instead of one per component op, which at kitti size is most of the
// iteration's time (the kernels take tens of microseconds).
#include <ATen/core/dispatch/Dispatcher.h>
#include <ATen/ops/zeros.h>
#include <c10/core/impl/LocalDispatchKeySet.h>
#include <torch/library.h>

#include <optional>
#include <tuple>
#include <vector>

#include "corr_lookup.h"
#include "feature_corr_lookup.h"
#include "geo_volume_lookup.h"

TORCH_LIBRARY_FRAGMENT(igev_ext, m) {
  // One call per GRU iteration: every volume lookup, then (with corr, or with left and right for the
  // on-the-fly mode) the correlation lookup as the last output; the lookup kernels above composed in
  // one op with one autograd step (csrc/geometry_lookup.cpp). Backward: grads of unused outputs may be
  // None; returns the volumes' gradients and the source's ([corr], [left, right] or []).
  m.def(
      "geometry_lookup(Tensor[] volumes, Tensor disp, float[] scales, int[] levels, int radius, Tensor? corr, "
      "Tensor? left, Tensor? right, int corr_levels) -> Tensor[]");
  m.def(
      "geometry_lookup_backward(Tensor?[] grads, Tensor[] volumes, Tensor disp, float[] scales, int[] levels, "
      "int radius, Tensor? corr, Tensor? left, Tensor? right, int corr_levels) -> (Tensor[], Tensor[])");
}

namespace igev_ext {
namespace {

using GeoVolumeLookup = std::vector<at::Tensor>(at::TensorList, const at::Tensor&, at::ArrayRef<double>,
                                                at::IntArrayRef, int64_t);
using GeoVolumeLookupBackward = std::vector<at::Tensor>(at::TensorList, at::TensorList, const at::Tensor&,
                                                        at::ArrayRef<double>, at::IntArrayRef, int64_t);
using CorrLookup = at::Tensor(const at::Tensor&, const at::Tensor&, int64_t, int64_t);
using CorrLookupBackward = at::Tensor(const at::Tensor&, const at::Tensor&, const at::Tensor&, int64_t, int64_t);
using FeatureCorrLookup = at::Tensor(const at::Tensor&, const at::Tensor&, const at::Tensor&, int64_t, int64_t);
using FeatureCorrLookupBackward = std::tuple<at::Tensor, at::Tensor>(const at::Tensor&, const at::Tensor&,
                                                                     const at::Tensor&, const at::Tensor&, int64_t,
                                                                     int64_t);

template <typename Signature>
c10::TypedOperatorHandle<Signature> component(const char* name) {
  return c10::Dispatcher::singleton().findSchemaOrThrow(name, "").typed<Signature>();
}

// The correlation source the op was given: the stored correlation, the features, or none.
enum class Source { kNone, kStored, kFeatures };

// geometry_lookup: the volumes (may be none), then one correlation source (corr, or left and right) or none.
inline void check_geometry_lookup(at::TensorList volumes, const at::Tensor& disp, at::ArrayRef<double> scales,
                                  at::IntArrayRef levels, int64_t radius, const std::optional<at::Tensor>& corr,
                                  const std::optional<at::Tensor>& left, const std::optional<at::Tensor>& right,
                                  int64_t corr_levels) {
  constexpr const char* op = "geometry_lookup";
  TORCH_CHECK_VALUE(!(corr.has_value() && (left.has_value() || right.has_value())), op,
                    ": give one correlation source, corr or left and right, not both");
  TORCH_CHECK_VALUE(left.has_value() == right.has_value(), op,
                    ": the on-the-fly correlation needs both left and right, got ",
                    left.has_value() ? "left without right" : "right without left");
  TORCH_CHECK_VALUE(!volumes.empty() || corr.has_value() || left.has_value(), op,
                    ": nothing to look up: no volumes and no correlation source");
  if (!volumes.empty()) {
    check_geo_volumes(volumes, disp, scales, levels, radius, op);
  } else {
    TORCH_CHECK_VALUE(scales.empty() && levels.empty(), op,
                      ": volumes, scales and levels must be of one length, got 0, ", scales.size(), " and ",
                      levels.size());
  }
  if (corr.has_value()) {
    check_corr(*corr, disp, corr_levels, radius, op, "corr_levels");
  } else if (left.has_value()) {
    check_corr_features(*left, *right, disp, corr_levels, radius, op, "corr_levels");
  } else {
    check_int(op, "corr_levels", corr_levels, 1, 63);
  }
}

// (after check_geometry_lookup: one source, both features or neither)
Source correlation_source(const c10::optional<at::Tensor>& corr, const c10::optional<at::Tensor>& left) {
  if (corr.has_value()) return Source::kStored;
  return left.has_value() ? Source::kFeatures : Source::kNone;
}

std::vector<at::Tensor> geometry_lookup(at::TensorList volumes, const at::Tensor& disp, at::ArrayRef<double> scales,
                                        at::IntArrayRef levels, int64_t radius, const c10::optional<at::Tensor>& corr,
                                        const c10::optional<at::Tensor>& left, const c10::optional<at::Tensor>& right,
                                        int64_t corr_levels) {
  check_geometry_lookup(volumes, disp, scales, levels, radius, corr, left, right, corr_levels);
  const Source source = correlation_source(corr, left);
  const at::AutoDispatchBelowADInplaceOrView below_autograd;  // the components' kernels, not their autograd
  std::vector<at::Tensor> outputs;
  if (!volumes.empty()) {
    static const auto lookup = component<GeoVolumeLookup>("igev_ext::geo_volume_lookup");
    outputs = lookup.call(volumes, disp, scales, levels, radius);
  }
  if (source == Source::kStored) {
    static const auto lookup = component<CorrLookup>("igev_ext::corr_lookup");
    outputs.push_back(lookup.call(*corr, disp, corr_levels, radius));
  } else if (source == Source::kFeatures) {
    static const auto lookup = component<FeatureCorrLookup>("igev_ext::feature_corr_lookup");
    outputs.push_back(lookup.call(*left, *right, disp, corr_levels, radius));
  }
  return outputs;
}

// grads: one per output of geometry_lookup (the volumes' first, then the correlation's); None for an
// unused output. Returns the volumes' gradients and the source's ([grad_corr], [grad_left, grad_right] or []).
std::tuple<std::vector<at::Tensor>, std::vector<at::Tensor>> geometry_lookup_backward(
    const c10::List<c10::optional<at::Tensor>>& grads, at::TensorList volumes, const at::Tensor& disp,
    at::ArrayRef<double> scales, at::IntArrayRef levels, int64_t radius, const c10::optional<at::Tensor>& corr,
    const c10::optional<at::Tensor>& left, const c10::optional<at::Tensor>& right, int64_t corr_levels) {
  check_geometry_lookup(volumes, disp, scales, levels, radius, corr, left, right, corr_levels);
  const Source source = correlation_source(corr, left);
  const size_t expected = volumes.size() + (source == Source::kNone ? 0 : 1);
  TORCH_CHECK(grads.size() == expected, "geometry_lookup_backward: expected ", expected,
              " gradients (one per output), got ", grads.size());
  // The gradient of output i, zeros of the output's shape (fp32, fp64 for fp64 sources) where it was unused.
  const auto grad_of = [&](size_t i, at::IntArrayRef shape, const at::Tensor& like) {
    const c10::optional<at::Tensor> grad = grads.get(i);
    if (grad.has_value() && grad->defined()) return *grad;
    return at::zeros(shape, like.options().dtype(lookup_dtype(like)));
  };
  const at::AutoDispatchBelowADInplaceOrView below_autograd;
  std::vector<at::Tensor> grad_volumes, grad_sources;
  if (!volumes.empty()) {
    std::vector<at::Tensor> volume_grads;
    for (size_t i = 0; i < volumes.size(); ++i)
      volume_grads.push_back(grad_of(i, geo_volume_lookup_shape(volumes[i], levels[i], radius), volumes[i]));
    static const auto backward = component<GeoVolumeLookupBackward>("igev_ext::geo_volume_lookup_backward");
    grad_volumes = backward.call(volume_grads, volumes, disp, scales, levels, radius);
  }
  if (source == Source::kStored) {
    static const auto backward = component<CorrLookupBackward>("igev_ext::corr_lookup_backward");
    grad_sources.push_back(
        backward.call(grad_of(volumes.size(), corr_lookup_shape(*corr, corr_levels, radius), *corr), *corr, disp,
                      corr_levels, radius));
  } else if (source == Source::kFeatures) {
    static const auto backward = component<FeatureCorrLookupBackward>("igev_ext::feature_corr_lookup_backward");
    auto [grad_left, grad_right] =
        backward.call(grad_of(volumes.size(), feature_corr_lookup_shape(*left, corr_levels, radius), *left), *left,
                      *right, disp, corr_levels, radius);
    grad_sources.push_back(grad_left);
    grad_sources.push_back(grad_right);
  }
  return {grad_volumes, grad_sources};
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CPU, m) {
  m.impl("geometry_lookup", &geometry_lookup);
  m.impl("geometry_lookup_backward", &geometry_lookup_backward);
}

#ifdef IGEV_EXT_WITH_CUDA
TORCH_LIBRARY_IMPL(igev_ext, CUDA, m) {
  m.impl("geometry_lookup", &geometry_lookup);
  m.impl("geometry_lookup_backward", &geometry_lookup_backward);
}
#endif

}  // namespace igev_ext
