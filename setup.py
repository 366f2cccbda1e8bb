"""Builds igev_ext._C: CPU kernels always, CUDA kernels when they can be built.

CUDA kernels are compiled when torch is a CUDA build, nvcc is found, and a GPU
is visible or FORCE_CUDA=1 (then TORCH_CUDA_ARCH_LIST defaults to 9.0, Hopper).
A CPU-only torch gives a CPU-only build. Install with
``pip install --no-build-isolation .`` (or ``-e .``) so the build uses the torch
that is already installed.
"""

import glob
import os
import sys

from setuptools import setup

import torch
from torch.utils.cpp_extension import CUDA_HOME, BuildExtension, CppExtension, CUDAExtension

def cuda_requested():
    if torch.version.cuda is None or CUDA_HOME is None:
        return False
    if os.environ.get("FORCE_CUDA", "0") == "1":
        os.environ.setdefault("TORCH_CUDA_ARCH_LIST", "9.0")
        return True
    return torch.cuda.is_available()


def extension():
    with_cuda = cuda_requested()
    sources = sorted(glob.glob("csrc/*.cpp") + glob.glob("csrc/cpu/*.cpp"))
    openmp = [] if sys.platform == "darwin" else ["-fopenmp"]
    cxx_flags = ["-O3"] + openmp
    if with_cuda:
        sources += sorted(glob.glob("csrc/cuda/*.cu"))
        print(f"igev_ext: building CPU and CUDA kernels (CUDA {torch.version.cuda}, "
              f"arch list {os.environ.get('TORCH_CUDA_ARCH_LIST', 'visible GPUs')})")
        return CUDAExtension(
            "igev_ext._C", sources,
            define_macros=[("IGEV_EXT_WITH_CUDA", "1")],
            extra_compile_args={"cxx": cxx_flags, "nvcc": ["-O3", "-lineinfo"]},
            extra_link_args=openmp)
    print("igev_ext: building CPU kernels only (no CUDA torch, no nvcc, or no visible GPU; FORCE_CUDA=1 to force)")
    return CppExtension("igev_ext._C", sources, extra_compile_args={"cxx": cxx_flags}, extra_link_args=openmp)


setup(
    name="igev_ext",
    version="0.1.0",
    description="C++/CUDA kernels for the IGEV++ family of stereo networks",
    packages=["igev_ext", "igev_ext.compat", "igev_ext.ops", "igev_ext.reference", "igevpp", "igevpp.datasets",
              "igevpp.models", "igevpp.training"],
    package_dir={"igev_ext": "igev_ext", "igevpp": "python/igevpp"},
    ext_modules=[extension()],
    cmdclass={"build_ext": BuildExtension},
    python_requires=">=3.9",
    install_requires=["torch>=2.4", "numpy"],
    # igev_ext needs only torch and numpy; the tools' optional packages (python/igevpp/extras.py says which
    # tool needs which): "tools" (images, pictures and charts, progress bars, training logs), "datasets" (Pillow,
    # and kornia for the colour augmentation where torchvision.transforms.v2 does not import: torchvision's
    # wheels must match the torch build, so it is not an extra here, and the registry's CUDA torchvision does
    # not import on a CPU torch), "export" (ONNX), "timm" and "safetensors" (pretrained backbones).
    extras_require={"bench": ["pytest-benchmark"], "test": ["pytest", "pytest-benchmark", "hypothesis"],
                    "tools": ["Pillow>=9.1", "tqdm", "tensorboard", "matplotlib>=3.6"],
                    "datasets": ["Pillow>=9.1", "kornia>=0.7"],
                    "export": ["onnx>=1.23", "onnxscript>=0.7", "onnxruntime>=1.32"],
                    "timm": ["timm>=0.5.4"], "safetensors": ["safetensors>=0.4"]},
    entry_points={"console_scripts": ["igev = igevpp.cli:main"]},
)
