// Micro-benchmark of geo_volume_lookup_backward_cuda_kernel variants at the train point (B8 C8 D48 64x192, r 4, the
// bench's disparity ramp), as run on 2026-12-21 (README.md next to it): v0 the kernel before 6a0d796 (a thread per
// pixel and chunk), "v1" the repo's csrc/cuda/geometry_lookup_kernels.cuh at the time, v2 a prototype keeping the
// windows per level (call 5 also ran a same-grid prototype, v1 of its table; not kept here). Built with
// nvcc -std=c++17 -O3 -arch=sm_90 lookup_bwd_bench.cu from this folder.
#include <cstdio>
#include <cstdlib>
#include <vector>
#include <random>
#include <cstring>
#include "../../../csrc/cuda/geometry_lookup_kernels.cuh"

using namespace igev_ext;

namespace v0 {
template <typename out_t, typename acc_t, bool kAccumulate>
__global__ void kernel(const acc_t* __restrict__ grad, VolumeShape n,
                                                       const acc_t* __restrict__ disp, acc_t scale, int64_t levels,
                                                       int64_t radius, out_t* __restrict__ grad_volume) {
  const int64_t HW = n.H * n.W, T = taps(radius), chunks = bin_chunks(n.D);
  const int64_t p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  IGEV_EXT_GRID_Z_LOOP(bc, n.B * n.C) {
    const int64_t b = bc / n.C, c = bc % n.C;
    const acc_t x = disp[b * HW + p] * scale;
    IGEV_EXT_GRID_Y_LOOP(chunk, chunks) {
      const int64_t d0 = chunk * kBinChunk;
      acc_t sum[kBinChunk];
      bool touched[kBinChunk];
#pragma unroll
      for (int i = 0; i < kBinChunk; ++i) sum[i] = acc_t(0), touched[i] = false;
      for (int64_t l = 0; l < levels; ++l) {
        const acc_t size = static_cast<acc_t>(int64_t(1) << l);
        const auto window = tap_window(x / size - static_cast<acc_t>(radius));
        if (!window.valid) continue;
        const acc_t* g = grad + ((b * levels + l) * n.C + c) * T * HW + p;  // tap t at g[t * HW]
#pragma unroll
        for (int i = 0; i < kBinChunk; ++i) {
          const int64_t j = (d0 + i) >> l, k = j - window.first;
          if (d0 + i >= n.D || j >= (n.D >> l) || k < 0 || k > T) continue;  // (n.D >> l: the sample pooling drops)
          sum[i] += bin_gradient(window.a, k, T, [&](int64_t t) { return g[t * HW]; }) / size;
          touched[i] = true;
        }
      }
#pragma unroll
      for (int i = 0; i < kBinChunk; ++i) {
        if (d0 + i >= n.D) break;
        out_t* element = grad_volume + (bc * n.D + d0 + i) * HW + p;
        if constexpr (kAccumulate) {
          if (touched[i]) *element += sum[i];
        } else {
          *element = static_cast<out_t>(sum[i]);
        }
      }
    }
  }
}

}  // namespace v0

namespace v2 {
// a thread per (pixel, b*c) loops over the chunks (grid y = 1): disp and the windows read once.
template <typename out_t, typename acc_t, bool kAccumulate, int kMaxLevels>
__global__ void kernel(const acc_t* __restrict__ grad, VolumeShape n, const acc_t* __restrict__ disp, acc_t scale,
                       int64_t levels, int64_t radius, out_t* __restrict__ grad_volume) {
  const int64_t HW = n.H * n.W;
  const int chunks = static_cast<int>(bin_chunks(n.D));
  const int T = static_cast<int>(taps(radius));
  const int64_t p = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (p >= HW) return;
  IGEV_EXT_GRID_Z_LOOP(bc, n.B * n.C) {
    const int64_t b = bc / n.C, c = bc % n.C;
    const acc_t x = disp[b * HW + p] * scale;
    int64_t firsts[kMaxLevels];
    acc_t as[kMaxLevels];
    bool valid[kMaxLevels];
#pragma unroll
    for (int l = 0; l < kMaxLevels; ++l) {
      const auto window = tap_window(x / static_cast<acc_t>(int64_t(1) << l) - static_cast<acc_t>(radius));
      firsts[l] = window.first, as[l] = window.a, valid[l] = l < levels && window.valid;
    }
    for (int chunk = 0; chunk < chunks; ++chunk) {
      const int d0 = chunk * kBinChunk;
      acc_t sum[kBinChunk];
      bool touched[kBinChunk];
#pragma unroll
      for (int i = 0; i < kBinChunk; ++i) sum[i] = acc_t(0), touched[i] = false;
      bool any = false;
#pragma unroll
      for (int l = 0; l < kMaxLevels; ++l) {
        if (!valid[l]) continue;
        const acc_t inv = acc_t(1) / static_cast<acc_t>(int64_t(1) << l);
        const int jb = d0 >> l, je = (d0 + kBinChunk - 1) >> l, bins = static_cast<int>(n.D >> l);
        if (firsts[l] > je || firsts[l] + T < jb) continue;
        const acc_t a = as[l];
        const acc_t* g = grad + ((b * levels + l) * n.C + c) * T * HW + p;
        int k = static_cast<int>(jb - firsts[l]);
        acc_t g_prev = (k >= 1 && k - 1 < T) ? g[(k - 1) * HW] : acc_t(0);
        acc_t g_cur = (k >= 0 && k < T) ? g[k * HW] : acc_t(0);
        int j = jb;
        acc_t bin = bin_gradient(a, k, T, [&](int64_t t) { return t == k ? g_cur : g_prev; }) * inv;
#pragma unroll
        for (int i = 0; i < kBinChunk; ++i) {
          const int ji = (d0 + i) >> l;
          if (ji != j) {
            j = ji, ++k, g_prev = g_cur;
            g_cur = (k >= 0 && k < T) ? g[k * HW] : acc_t(0);
            bin = bin_gradient(a, k, T, [&](int64_t t) { return t == k ? g_cur : g_prev; }) * inv;
          }
          if (d0 + i >= n.D || j >= bins || k < 0 || k > T) continue;
          sum[i] += bin;
          touched[i] = true;
          any = true;
        }
      }
      if (!kAccumulate || any) {
#pragma unroll
        for (int i = 0; i < kBinChunk; ++i) {
          if (d0 + i >= n.D) break;
          out_t* element = grad_volume + (bc * n.D + d0 + i) * HW + p;
          if constexpr (kAccumulate) {
            if (touched[i]) *element += sum[i];
          } else {
            *element = static_cast<out_t>(sum[i]);
          }
        }
      }
    }
  }
}
}  // namespace v2

#define CK(x) do { cudaError_t e = (x); if (e != cudaSuccess) { printf("CUDA %s at %d\n", cudaGetErrorString(e), __LINE__); exit(1); } } while (0)

int main() {
  const int B = 8, C = 8, D = 48, H = 64, W = 192, r = 4, T = 2 * r + 1;
  const int64_t HW = H * W;
  std::mt19937 rng(0);
  std::normal_distribution<float> normal;
  std::uniform_real_distribution<float> uni;
  std::vector<float> disp(B * HW);
  for (int b = 0; b < B; ++b) for (int h = 0; h < H; ++h) for (int w = 0; w < W; ++w)
    disp[(b * H + h) * W + w] = 2.f + (0.6f * W - 2.f) * w / (W - 1) + uni(rng);
  float *d_disp; CK(cudaMalloc(&d_disp, disp.size() * 4)); CK(cudaMemcpy(d_disp, disp.data(), disp.size() * 4, cudaMemcpyHostToDevice));
  struct Vol { int levels; float scale; };
  const Vol vols[3] = {{2, 1.f}, {1, 0.5f}, {1, 0.25f}};
  VolumeShape n{B, C, D, H, W};
  const int64_t vol_elems = int64_t(B) * C * D * HW;
  for (const bool accumulate : {true, false}) {
  for (const auto& v : vols) {
    const int64_t grad_elems = int64_t(B) * v.levels * C * T * HW;
    std::vector<float> g(grad_elems), init(vol_elems);
    for (auto& e : g) e = normal(rng);
    for (auto& e : init) e = normal(rng);
    float *d_g, *d_out0, *d_out1, *d_out2;
    CK(cudaMalloc(&d_g, grad_elems * 4)); CK(cudaMemcpy(d_g, g.data(), grad_elems * 4, cudaMemcpyHostToDevice));
    for (float** o : {&d_out0, &d_out1, &d_out2}) { CK(cudaMalloc(o, vol_elems * 4)); CK(cudaMemcpy(*o, init.data(), vol_elems * 4, cudaMemcpyHostToDevice)); }
    const dim3 grid0 = pixel_grid(HW, bin_chunks(n.D), int64_t(B) * C), grid2 = pixel_grid(HW, 1, int64_t(B) * C);
    auto launch = [&](int which, float* out) {
      if (accumulate) {
        if (which == 0) v0::kernel<float, float, true><<<grid0, kElementThreads>>>(d_g, n, d_disp, v.scale, v.levels, r, out);
        if (which == 1) geo_volume_lookup_backward_cuda_kernel<float, float, true><<<volume_backward_grid(n), kElementThreads>>>(d_g, n, d_disp, v.scale, v.levels, r, out);
        if (which == 2) v2::kernel<float, float, true, 2><<<grid2, kElementThreads>>>(d_g, n, d_disp, v.scale, v.levels, r, out);
      } else {
        if (which == 0) v0::kernel<float, float, false><<<grid0, kElementThreads>>>(d_g, n, d_disp, v.scale, v.levels, r, out);
        if (which == 1) geo_volume_lookup_backward_cuda_kernel<float, float, false><<<volume_backward_grid(n), kElementThreads>>>(d_g, n, d_disp, v.scale, v.levels, r, out);
        if (which == 2) v2::kernel<float, float, false, 2><<<grid2, kElementThreads>>>(d_g, n, d_disp, v.scale, v.levels, r, out);
      }
    };
    float* outs[3] = {d_out0, d_out1, d_out2};
    for (int w = 0; w < 3; ++w) launch(w, outs[w]);
    CK(cudaDeviceSynchronize());
    std::vector<float> o0(vol_elems), o1(vol_elems);
    CK(cudaMemcpy(o0.data(), d_out0, vol_elems * 4, cudaMemcpyDeviceToHost));
    for (int w = 1; w < 3; ++w) {
      CK(cudaMemcpy(o1.data(), outs[w], vol_elems * 4, cudaMemcpyDeviceToHost));
      printf("accumulate=%d levels=%d scale=%.2f: v%d bitwise equal to v0: %s\n", accumulate, v.levels, v.scale, w,
             std::memcmp(o0.data(), o1.data(), vol_elems * 4) == 0 ? "yes" : "NO");
    }
    cudaEvent_t e0, e1; cudaEventCreate(&e0); cudaEventCreate(&e1);
    for (int round = 0; round < 3; ++round) {
      for (int w = 0; w < 3; ++w) {
        for (int i = 0; i < 5; ++i) launch(w, outs[w]);
        cudaEventRecord(e0);
        for (int i = 0; i < 50; ++i) launch(w, outs[w]);
        cudaEventRecord(e1); cudaEventSynchronize(e1);
        float ms; cudaEventElapsedTime(&ms, e0, e1);
        printf("  round %d v%d: %.1f us\n", round, w, ms * 1000 / 50);
      }
    }
    CK(cudaGetLastError());
    cudaFree(d_g); cudaFree(d_out0); cudaFree(d_out1); cudaFree(d_out2);
  }
  }
  return 0;
}
