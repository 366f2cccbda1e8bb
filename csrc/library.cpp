// The igev_ext operator library. Each op's front, csrc/<op>.h, holds its schemas (declared by its CPU unit,
// csrc/cpu/<op>_cpu.cpp, which every build compiles), checks, output shapes and host side; its kernels register
// per device in csrc/cpu and csrc/cuda; fake kernels and autograd are registered from Python
// (igev_ext/ops/<op>.py). This definition only claims the namespace, once per library.
#include <torch/library.h>

TORCH_LIBRARY(igev_ext, m) {}
