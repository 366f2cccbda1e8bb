// The igev_ext operator library. Each op declares its own schemas in its front, csrc/<op>.cpp
// (TORCH_LIBRARY_FRAGMENT), next to its checks and output shapes in csrc/<op>.h; its kernels register
// per device in csrc/cpu and csrc/cuda; fake kernels and autograd are registered from Python
// (igev_ext/ops/<op>.py). This definition only claims the namespace, once per library.
#include <torch/library.h>

TORCH_LIBRARY(igev_ext, m) {}
