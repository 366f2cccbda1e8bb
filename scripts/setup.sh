#!/usr/bin/env bash
# Installs igev_ext and igevpp (editable) into the current Python.
# Reuses an installed torch (the GPU machine's CUDA build, say); installs
# torch==2.13.0 only where none is installed, and the other build and test
# dependencies only where missing, so it also works without a package registry.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

if ! "$PY" -c "import torch" 2>/dev/null; then
  echo "setup: installing torch==2.13.0"
  "$PY" -m pip install -q torch==2.13.0
fi
missing=$("$PY" - <<'PYEOF'
import importlib.util
# Pillow and matplotlib: the tools' image and picture tests (the tools extra, setup.py)
wanted = {"numpy": "numpy", "ninja": "ninja", "setuptools": "setuptools", "pytest": "pytest",
          "pytest_benchmark": "pytest-benchmark", "hypothesis": "hypothesis", "PIL": "Pillow",
          "matplotlib": "matplotlib"}
print(" ".join(pkg for mod, pkg in wanted.items() if importlib.util.find_spec(mod) is None))
PYEOF
)
if [ -n "$missing" ]; then
  echo "setup: installing $missing"
  "$PY" -m pip install -q $missing
fi
# The build prints nothing until it ends (pip -q): say what it does and how long it takes.
echo "setup: building igev_ext's C++ kernels (pip install -e .): about 4 minutes on 2 cores for a first build, quiet until done"
start=$SECONDS
"$PY" -m pip install -q --no-build-isolation --no-deps -e .
echo "setup: built in $((SECONDS - start)) s"
command -v pyenv >/dev/null 2>&1 && pyenv rehash || true
"$PY" -c "import igev_ext; print(igev_ext.backend())"
