#!/usr/bin/env bash
# Installs igev_ext and igevpp (editable) into the current Python.
# Reuses an installed torch (the GPU machine's CUDA build, say); installs
# torch==2.13.0 only where none is installed, and the other build and test
# dependencies only where missing, so it also works without a package registry.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

if ! "$PY" -c "import torch" 2>/dev/null; then
  "$PY" -m pip install -q torch==2.13.0
fi
missing=$("$PY" - <<'PYEOF'
import importlib.util
wanted = {"numpy": "numpy", "ninja": "ninja", "setuptools": "setuptools", "pytest": "pytest",
          "pytest_benchmark": "pytest-benchmark", "hypothesis": "hypothesis"}
print(" ".join(pkg for mod, pkg in wanted.items() if importlib.util.find_spec(mod) is None))
PYEOF
)
if [ -n "$missing" ]; then
  "$PY" -m pip install -q $missing
fi
"$PY" -m pip install -q --no-build-isolation --no-deps -e .
command -v pyenv >/dev/null 2>&1 && pyenv rehash || true
"$PY" -c "import igev_ext; print(igev_ext.backend())"
