"""Backend selection: the native library when it loads, the reference (with one warning) when not."""

import json
import os
import subprocess
import sys
import textwrap

import pytest
import torch

import igev_ext

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

PROBE = textwrap.dedent("""
    import json, sys, warnings
    {prelude}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        import igev_ext
        import torch
        left, right = torch.randn(2, 8, 3, 9), torch.randn(2, 8, 3, 9)
        volume = igev_ext.gwc_volume(left, right, 5, 4)
        igev_ext.gwc_volume(left, right, 5, 4)
    info = igev_ext.backend()
    print(json.dumps({{
        "active": info.active, "cuda": info.cuda_kernels, "error": info.load_error,
        "warnings": [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)],
        "matches_reference": bool(torch.equal(volume, igev_ext.reference.gwc_volume(left, right, 5, 4))),
    }}))
""")


def probe(prelude: str = "", **env) -> dict:
    result = subprocess.run([sys.executable, "-c", PROBE.format(prelude=prelude)], cwd=REPO, capture_output=True,
                            text=True, env={**os.environ, **env}, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_native_backend_is_active_here():
    info = igev_ext.backend()
    assert info.active == "native" and info.cpu_kernels and info.load_error is None
    assert "native" in str(info)
    if torch.cuda.is_available():
        assert info.cuda_kernels, "a GPU is visible, so setup.py must have built the CUDA kernels"


@pytest.mark.parametrize("how", ["library missing", "disabled by environment"])
def test_reference_fallback_warns_once_and_works(how):
    if how == "library missing":  # what a failed build or an ABI mismatch looks like to the import
        result = probe(prelude="sys.modules['igev_ext._C'] = None")
    else:
        result = probe(IGEV_EXT_BACKEND="reference")
    assert result["active"] == "reference" and result["cuda"] is False
    assert len(result["warnings"]) == 1, result["warnings"]
    assert "could not be loaded" in result["warnings"][0] and "reference" in result["warnings"][0]
    assert result["error"]
    assert result["matches_reference"]
