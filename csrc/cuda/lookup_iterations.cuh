// The host side of LookupIterations (geometry_lookup_kernels.cuh), shared by the lookups' accumulating CUDA entries
// (geo_volume_lookup_cuda.cu, corr_lookup_cuda.cu): one launch's lookups out of a training step's list.
#pragma once

#include <ATen/core/Tensor.h>

#include <algorithm>
#include <vector>

#include "geometry_lookup_kernels.cuh"

namespace igev_ext {
namespace {

// Lookups first .. first + kMaxLookupIterations - 1 (or to the end) of the output gradients gs and disparities xs,
// contiguous, of dtype scalar_t.
template <typename scalar_t>
LookupIterations<scalar_t> lookup_iterations(const std::vector<at::Tensor>& gs, const std::vector<at::Tensor>& xs,
                                             size_t first) {
  LookupIterations<scalar_t> lookups{};
  lookups.count = static_cast<int>(std::min<size_t>(kMaxLookupIterations, gs.size() - first));
  for (int k = 0; k < lookups.count; ++k) {
    lookups.grad[k] = gs[first + k].const_data_ptr<scalar_t>();
    lookups.disp[k] = xs[first + k].const_data_ptr<scalar_t>();
  }
  return lookups;
}

}  // namespace
}  // namespace igev_ext
