// The host entries' check that a block-tiled grid fits one launch.
#pragma once

#include <c10/util/Exception.h>

#include "launch_grid.cuh"

namespace igev_ext {
namespace {

inline void check_cuda_grid(const TileGrid& grid, const char* op) {
  TORCH_CHECK(grid.fits(), op, ": input too large for one launch (grid ", grid.x, " x ", grid.y, " x ", grid.z, ")");
}

}  // namespace
}  // namespace igev_ext
