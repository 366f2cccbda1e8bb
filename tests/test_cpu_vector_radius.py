"""The CPU's vectorised window gather (csrc/cpu/vectorized_loops.h, AVX-512 or AVX2 where the CPU has it) at
every radius: windows of 2r + 2 slots gathered ten slots at a time, the rest two at a time. Contiguous volumes
take it, channels-last ones the pixel-by-pixel gather, which does the same arithmetic in the same order: the
two agree bitwise, and both match float64 math."""

import pytest
import torch

import igev_ext
from helpers import oracle_geo

# 0..5 (windows of 2..12 slots: one chunk, or 10 + 2), 9 (two whole chunks), 12 (10 + 10 + 2 + 2 + 2)
RADII = [0, 1, 2, 3, 4, 5, 9, 12]


def _wide_rows(dtype, generator):
    """Rows of 120 pixels (past the vector groups' 16 fp32 / 8 fp64 pixels), smooth, ragged, negative and far
    disparities, the second batch's rows spread wider than a group's gather covers."""
    volume = torch.randn(2, 4, 64, 3, 120, generator=generator, dtype=torch.float64)
    disp = torch.linspace(-3, 62, 120, dtype=torch.float64).view(1, 1, 1, 120) + torch.rand(
        2, 1, 3, 120, generator=generator, dtype=torch.float64) * torch.tensor([0.5, 12.0]).view(2, 1, 1, 1)
    disp[0, 0, 1, 40:50] = torch.tensor([1e4, -1e4, 7.0, 7.0, 0.0, 63.0, 64.0, -1.0, 23.5, 23.5])
    return volume, disp.float()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("radius", RADII)
def test_vector_gather_any_radius(radius, dtype, generator):
    volume, disp = _wide_rows(dtype, generator)
    source = volume.to(dtype)
    strided = source.to(memory_format=torch.channels_last_3d)
    out = igev_ext.geo_volume_lookup([source], disp, (1.0,), (2,), radius)[0]
    pixelwise = igev_ext.geo_volume_lookup([strided], disp, (1.0,), (2,), radius)[0]
    assert torch.equal(out, pixelwise)
    expected = oracle_geo(volume, disp.double(), 1.0, 2, radius)
    torch.testing.assert_close(out.double(), expected, rtol=0, atol=2e-5 if dtype == torch.float32 else 1e-10)
    # The disparity gradient gathers the same windows.
    grad = torch.randn(out.shape, generator=generator, dtype=out.dtype)
    grad_disp = torch.ops.igev_ext.geo_volume_lookup_disp_backward([grad], [source], disp, (1.0,), (2,), radius)
    pixelwise_disp = torch.ops.igev_ext.geo_volume_lookup_disp_backward([grad], [strided], disp, (1.0,), (2,), radius)
    assert torch.equal(grad_disp, pixelwise_disp)
