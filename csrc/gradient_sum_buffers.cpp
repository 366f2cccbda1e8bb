// gradient_sum_buffers' front: its schema and its one kernel for every device. The zeroed buffers into
// which a training step's lookups add their sources' gradients (the *_backward_accumulate ops): of each
// source's shape, contiguous, in its lookup_dtype (lookup.h). Allocated here rather than with torch.zeros
// so that CPU buffers get huge pages (empty_output): at kitti size each is ~46 MB of first-touch faults, as
// costly as a lookup iteration.
#include <torch/library.h>

#include <vector>

#include "lookup.h"
#include "output_tensor.h"

TORCH_LIBRARY_FRAGMENT(igev_ext, m) {
  // Zeroed buffers for those sums: fp32 (fp64 for fp64 sources), contiguous, one per source's shape.
  m.def("gradient_sum_buffers(Tensor[] sources) -> Tensor[]");
}

namespace igev_ext {
namespace {

std::vector<at::Tensor> gradient_sum_buffers(at::TensorList sources) {
  std::vector<at::Tensor> buffers;
  buffers.reserve(sources.size());
  for (const auto& source : sources)
    buffers.push_back(empty_output(source.sizes(), source.options().dtype(lookup_dtype(source))).zero_());
  return buffers;
}

}  // namespace

TORCH_LIBRARY_IMPL(igev_ext, CompositeExplicitAutograd, m) { m.impl("gradient_sum_buffers", &gradient_sum_buffers); }

}  // namespace igev_ext
