"""Shared test helpers: seeded inputs and per-dtype comparisons."""

import torch

TOLERANCES = {  # max abs error allowed, relative to the expected tensor's largest magnitude
    torch.float64: 1e-12,
    torch.float32: 1e-5,
    torch.float16: 2e-3,
    torch.bfloat16: 1.6e-2,
}


def features(shape, dtype, device, generator):
    """Left and right features ``[B, C, H, W]`` of ``shape[:4]``, standard normal."""
    batch, channels, height, width = shape[:4]
    left = torch.randn(batch, channels, height, width, generator=generator, dtype=torch.float64)
    right = torch.randn(batch, channels, height, width, generator=generator, dtype=torch.float64)
    return left.to(device, dtype), right.to(device, dtype)


def assert_close(actual, expected, dtype, tolerance=None):
    scale = max(expected.abs().max().item(), 1.0) if expected.numel() else 1.0
    assert not torch.isnan(actual).any(), "NaN in output: an element was not written"
    error = (actual.double().cpu() - expected.double().cpu()).abs().max().item() if actual.numel() else 0.0
    allowed = (tolerance or TOLERANCES[dtype]) * scale
    assert error <= allowed, f"max abs error {error} > {allowed}"
