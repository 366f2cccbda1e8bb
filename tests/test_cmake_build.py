"""The CMake library build (for C++ users) compiles and registers working ops when loaded."""

import os
import shutil
import subprocess
import sys
import textwrap

import torch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_cmake_library_builds_and_loads(tmp_path):
    cmake = shutil.which("cmake")
    assert cmake, "cmake is needed to prove the library build (apt-get install cmake)"
    build = tmp_path / "build"
    subprocess.run([cmake, "-S", REPO, "-B", str(build), f"-DCMAKE_PREFIX_PATH={torch.utils.cmake_prefix_path}"],
                   check=True, capture_output=True)
    subprocess.run([cmake, "--build", str(build), "-j", str(os.cpu_count() or 2)], check=True, capture_output=True)
    library = build / "libigev_ext.so"
    assert library.exists()
    # A fresh interpreter: the package's own _C stays unloaded (two registrations of one op library would clash).
    check = textwrap.dedent(f"""
        import torch, igev_ext
        torch.ops.load_library({str(library)!r})
        left, right = torch.randn(2, 8, 3, 9), torch.randn(2, 8, 3, 9)
        volume = torch.ops.igev_ext.gwc_volume(left, right, 5, 4)
        torch.testing.assert_close(volume, igev_ext.reference.gwc_volume(left, right, 5, 4))
        grad = torch.randn_like(volume)
        gl, gr = torch.ops.igev_ext.gwc_volume_backward(grad, left, right, 5, 4)
        l, r = left.requires_grad_(), right.requires_grad_()
        el, er = torch.autograd.grad(igev_ext.reference.gwc_volume(l, r, 5, 4), (l, r), grad)
        torch.testing.assert_close(gl, el)
        torch.testing.assert_close(gr, er)
        print("ok")
    """)
    result = subprocess.run([sys.executable, "-c", check], cwd=REPO, capture_output=True, text=True,
                            env={**os.environ, "IGEV_EXT_BACKEND": "reference"})
    assert result.returncode == 0 and result.stdout.strip().endswith("ok"), result.stderr
