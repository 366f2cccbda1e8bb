// csrc/cuda/gwc_volume_cuda.cu's device code, patch_volume_kernels.cuh and correlation_gather.cuh run on the CPU
// (cooperative threads: shared memory, barriers and warp shuffles as on the GPU) with the launch geometry
// and vector-access choices of gwc_volume_cuda.cu, patch_volume_cuda.cu and correlation_gather_launch.cuh,
// for tests/test_cuda_volume_kernels_emulated.py (ctypes). Features [B, C, H, W] contiguous (shape: B, C, H, W),
// weights [O, G, k] in the accumulation type, as the host entries pass them. Every entry in float64 (_f64)
// and in bfloat16 with float accumulation (_bf16: the 2-byte paths).
#include "emulation.h"

#include "bfloat16.h"
#include "correlation_gather.cuh"
#include "gwc_volume_cuda.cu"  // its device code: IGEV_EXT_DEVICE_CODE_ONLY
#include "patch_volume_kernels.cuh"

using namespace igev_ext;

namespace {

template <typename scalar_t>
struct Accumulation {
  using type = double;
};
template <>
struct Accumulation<BFloat16> {
  using type = float;
};

struct Features {
  int64_t B, C, H, W;
  explicit Features(const int64_t* n) : B(n[0]), C(n[1]), H(n[2]), W(n[3]) {}
};

template <typename scalar_t>
bool vector_access(int64_t W, std::initializer_list<const void*> pointers) {
  bool vector = W % 4 == 0;
  for (const void* p : pointers) vector = vector && aligned4(p, sizeof(scalar_t));
  return vector;
}

// n elements of T at a 64-byte boundary, as at::empty allocates (the kernels' 4-wide access needs 4 elements),
// poisoned with NaN.
template <typename T>
class AlignedBuffer {
 public:
  explicit AlignedBuffer(size_t n) : storage_(n + 64 / sizeof(T), T(std::nan(""))) {
    const auto address = reinterpret_cast<uintptr_t>(storage_.data());
    data_ = storage_.data() + (64 - address % 64) % 64 / sizeof(T);
  }
  T* data() { return data_; }

 private:
  std::vector<T> storage_;
  T* data_;
};

void check_grid(const TileGrid& grid) {
  if (!grid.fits()) emulation::fail("grid too large for one launch", 0);
}

template <typename scalar_t>
void gwc_forward(const scalar_t* left, const scalar_t* right, const int64_t* shape, int64_t D, int64_t G,
                 scalar_t* volume) {
  using acc_t = typename Accumulation<scalar_t>::type;
  const Features f(shape);
  const TileGrid grid = gwc_forward_grid(f.B, G, f.H, f.W);
  check_grid(grid);
  const GwcVolumeForwardParams<scalar_t, acc_t> params{left, right, volume, f.C, f.H, f.W, D, G,
                                                      acc_t(1) / static_cast<acc_t>(f.C / G)};
  const bool vector4 = vector_access<scalar_t>(f.W, {left, right, volume});
  const bool pairs8 = f.W % 8 == 0 && aligned4(volume, 2 * sizeof(scalar_t));
  dispatch_row_layout<scalar_t>(vector4, pairs8, [&](auto layout) {
    emulate_cooperative_launch(grid.dims(), dim3(kTileThreads), 0,
                               gwc_volume_forward_cuda_kernel<scalar_t, acc_t, decltype(layout)::value>, params);
  });
}

// correlation_gather_launch.cuh's launch_correlation_gather.
template <typename scalar_t, typename acc_t, typename Gradient>
void gather(const Gradient& gradient, const scalar_t* left, const scalar_t* right, const Features& f, int64_t G,
            scalar_t* grad_left, scalar_t* grad_right, int64_t h_begin, int64_t rows) {
  const int64_t Cg = f.C / G;
  const TileGrid grid = gather_grid(f.B, G, rows, f.W, Cg);
  check_grid(grid);
  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(Cg);
  const bool vector = vector_access<scalar_t>(f.W, {left, right, grad_left, grad_right});
  const CorrelationGatherParams<scalar_t, acc_t> left_params{right, grad_left, f.C, f.H, f.W, G, h_begin, rows,
                                                             inv_cg, vector};
  const CorrelationGatherParams<scalar_t, acc_t> right_params{left, grad_right, f.C, f.H, f.W, G, h_begin, rows,
                                                              inv_cg, vector};
  emulate_cooperative_launch(grid.dims(), gather_block(), 0,
                             correlation_gather_cuda_kernel<scalar_t, acc_t, false, Gradient>, gradient, left_params);
  emulate_cooperative_launch(grid.dims(), gather_block(), 0,
                             correlation_gather_cuda_kernel<scalar_t, acc_t, true, Gradient>, gradient, right_params);
}

template <typename scalar_t>
void gwc_backward(const scalar_t* grad, const scalar_t* left, const scalar_t* right, const int64_t* shape, int64_t D,
                  int64_t G, scalar_t* grad_left, scalar_t* grad_right) {
  using acc_t = typename Accumulation<scalar_t>::type;
  const Features f(shape);
  const StoredVolumeGradient<scalar_t, acc_t> gradient{grad, G, D, f.H, vector_access<scalar_t>(f.W, {grad})};
  gather<scalar_t, acc_t>(gradient, left, right, f, G, grad_left, grad_right, 0, f.H);
}

// patch_volume_cuda.cu's launch_patch_volume_forward; weight [O, G, k].
template <typename scalar_t, typename acc_t = typename Accumulation<scalar_t>::type>
void patch_forward(const scalar_t* left, const scalar_t* right, const acc_t* weight, const int64_t* shape, int64_t O,
                   int64_t k, int64_t max_disp, int64_t G, scalar_t* out) {
  const Features f(shape);
  const int64_t J = max_disp / k;
  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(f.C / G);
  const bool vector = vector_access<scalar_t>(f.W, {left, right, out});
  const PatchVolumeForwardParams<scalar_t, acc_t> params{left, right, weight, out, f.C, f.H, f.W, G, O, J, k, inv_cg,
                                                         vector};
  const bool tiled = dispatch_tiled_patch_size(k, [&](auto patch) {
    constexpr int K = decltype(patch)::value;
    const TileGrid grid = patch_forward_tiled_grid<K>(f.B, f.H, O, f.W);
    check_grid(grid);
    emulate_cooperative_launch(grid.dims(), dim3(kTileThreads), 0,
                               patch_volume_forward_tiled_cuda_kernel<scalar_t, acc_t, K>, params);
  });
  if (tiled) return;
  const TileGrid grid = patch_forward_direct_grid(f.B, f.H, O, f.W, J);
  check_grid(grid);
  emulate_cooperative_launch(grid.dims(), dim3(kForwardThreads), 0, patch_volume_forward_cuda_kernel<scalar_t, acc_t>,
                             params);
}

// patch_volume_cuda.cu's patch_volume_backward_cuda: the gathers, and the weight gradient's per-block partials
// summed over blocks in order (the host sums them with at::sum).
template <typename scalar_t, typename acc_t = typename Accumulation<scalar_t>::type>
void patch_backward(const scalar_t* grad, const scalar_t* left, const scalar_t* right, const acc_t* weight,
                    const int64_t* shape, int64_t O, int64_t k, int64_t max_disp, int64_t G, scalar_t* grad_left,
                    scalar_t* grad_right, acc_t* grad_weight) {
  const Features f(shape);
  const int64_t J = max_disp / k;
  const bool grad_vector = vector_access<scalar_t>(f.W, {grad});
  const auto run_gather = [&](auto rows) {
    const PatchVolumeGradient<scalar_t, acc_t, decltype(rows)::value> gradient{grad, weight, O, G, J, k, f.H, max_disp,
                                                                              grad_vector};
    gather<scalar_t, acc_t>(gradient, left, right, f, G, grad_left, grad_right, 0, f.H);
  };
  if (!dispatch_tiled_patch_size(k, run_gather)) run_gather(std::integral_constant<int, 1>{});

  const acc_t inv_cg = acc_t(1) / static_cast<acc_t>(f.C / G);
  const bool vector = vector_access<scalar_t>(f.W, {grad, left, right});
  std::vector<acc_t> partials;
  const auto params_for = [&](const WeightGradGrid& grid) {  // the partials of the path's grid
    partials.assign(grid.partial_blocks * O * G * k, std::nan(""));
    return PatchWeightGradParams<scalar_t, acc_t>{grad, left, right, partials.data(), f.C, f.H, f.W, G, O, J, k,
                                                  inv_cg, vector};
  };
  const bool tiled = dispatch_tiled_patch_size(k, [&](auto patch) {
    constexpr int K = decltype(patch)::value;
    const WeightGradGrid grid = patch_weight_grad_tiled_grid(f.B, f.H, f.W, G);
    check_grid(grid.grid);
    emulate_cooperative_launch(grid.grid.dims(), dim3(kTileThreads), 0,
                               patch_volume_weight_grad_tiled_cuda_kernel<scalar_t, acc_t, K>, params_for(grid));
  });
  if (!tiled) {
    const WeightGradGrid grid = patch_weight_grad_direct_grid(f.B, f.H);
    check_grid(grid.grid);
    emulate_cooperative_launch(grid.grid.dims(), dim3(kWeightGradThreads), 0,
                               patch_volume_weight_grad_cuda_kernel<scalar_t, acc_t>, params_for(grid));
  }
  const int64_t weights = O * G * k, blocks = static_cast<int64_t>(partials.size()) / weights;
  for (int64_t i = 0; i < weights; ++i) {
    grad_weight[i] = acc_t(0);
    for (int64_t block = 0; block < blocks; ++block) grad_weight[i] += partials[block * weights + i];
  }
}

// patch_volume_cuda.cu's multi_range_volumes_backward_cuda, feature gradients: V's gradient chunk by chunk of
// image rows from every output's gradient (grads[i] null: none reached output i), each chunk's rows gathered.
// ranges[0] is the slice's; weights[i] [O[i], G, ranges[i + 1] / ranges[0]] is range i + 1's.
template <typename scalar_t, typename acc_t = typename Accumulation<scalar_t>::type>
void multi_range_backward(const scalar_t* const* grads, const scalar_t* left, const scalar_t* right,
                          const acc_t* const* weights, const int64_t* O, const int64_t* ranges, int64_t count,
                          const int64_t* shape, int64_t G, scalar_t* grad_left, scalar_t* grad_right) {
  const Features f(shape);
  if (count > kMaxRanges) return emulation::fail("more ranges than the CUDA kernel takes", 0);
  MultiRangeGradients<scalar_t, acc_t> spec{};
  spec.count = static_cast<int>(count), spec.G = G, spec.J = ranges[0];
  bool vector = f.W % 4 == 0;
  for (int64_t i = 0; i < count; ++i) {
    if (grads[i] != nullptr) vector = vector && aligned4(grads[i], sizeof(scalar_t));
    spec.ranges[i] = i == 0 ? RangeGradient<scalar_t, acc_t>{grads[i], nullptr, G, 1}
                            : RangeGradient<scalar_t, acc_t>{grads[i], weights[i - 1], O[i - 1], ranges[i] / ranges[0]};
  }
  const int64_t bins = std::min(ranges[count - 1], f.W);
  const int64_t chunk_rows = multi_range_chunk_rows(f.H);
  AlignedBuffer<acc_t> chunk(f.B * G * bins * chunk_rows * f.W);
  for (int64_t h0 = 0; h0 < f.H; h0 += chunk_rows) {
    const int64_t rows = std::min(chunk_rows, f.H - h0);
    const TileGrid grid = multi_range_gradient_grid(f.B, rows, G, f.W, bins);
    check_grid(grid);
    emulate_cooperative_launch(grid.dims(), dim3(kChunkThreads), 0,
                               multi_range_volume_gradient_cuda_kernel<scalar_t, acc_t>, spec, chunk.data(), h0, rows,
                               chunk_rows, bins, f.H, f.W, vector);
    const VolumeGradientRows<acc_t> gradient{chunk.data(), G, bins, h0, chunk_rows, f.W % 4 == 0};
    gather<scalar_t, acc_t>(gradient, left, right, f, G, grad_left, grad_right, h0, rows);
  }
}

}  // namespace

extern "C" {

#define IGEV_EXT_VOLUME_ENTRIES(suffix, scalar_t, acc_t)                                                             \
  void gwc_forward_##suffix(const scalar_t* left, const scalar_t* right, const int64_t* shape, int64_t D, int64_t G, \
                            scalar_t* volume) {                                                                      \
    gwc_forward(left, right, shape, D, G, volume);                                                                   \
  }                                                                                                                  \
  void gwc_backward_##suffix(const scalar_t* grad, const scalar_t* left, const scalar_t* right, const int64_t* shape, \
                             int64_t D, int64_t G, scalar_t* grad_left, scalar_t* grad_right) {                      \
    gwc_backward(grad, left, right, shape, D, G, grad_left, grad_right);                                             \
  }                                                                                                                  \
  void patch_forward_##suffix(const scalar_t* left, const scalar_t* right, const acc_t* weight, const int64_t* shape, \
                              int64_t O, int64_t k, int64_t max_disp, int64_t G, scalar_t* out) {                    \
    patch_forward(left, right, weight, shape, O, k, max_disp, G, out);                                               \
  }                                                                                                                  \
  void patch_backward_##suffix(const scalar_t* grad, const scalar_t* left, const scalar_t* right, const acc_t* weight, \
                               const int64_t* shape, int64_t O, int64_t k, int64_t max_disp, int64_t G,              \
                               scalar_t* grad_left, scalar_t* grad_right, acc_t* grad_weight) {                      \
    patch_backward(grad, left, right, weight, shape, O, k, max_disp, G, grad_left, grad_right, grad_weight);         \
  }                                                                                                                  \
  void multi_range_backward_##suffix(const scalar_t* const* grads, const scalar_t* left, const scalar_t* right,      \
                                     const acc_t* const* weights, const int64_t* O, const int64_t* ranges,           \
                                     int64_t count, const int64_t* shape, int64_t G, scalar_t* grad_left,            \
                                     scalar_t* grad_right) {                                                         \
    multi_range_backward(grads, left, right, weights, O, ranges, count, shape, G, grad_left, grad_right);            \
  }

IGEV_EXT_VOLUME_ENTRIES(f64, double, double)
IGEV_EXT_VOLUME_ENTRIES(bf16, BFloat16, float)

}  // extern "C"
