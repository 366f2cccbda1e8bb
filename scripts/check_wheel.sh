#!/usr/bin/env bash
# Proves a regular (non-editable) install works: builds a wheel against the
# installed torch, installs it into a fresh venv that reuses the system's
# packages, and runs the ops from outside the source tree.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3 -m pip wheel -q --no-build-isolation --no-deps -w "$work/wheel" . >"$work/build.log" 2>&1 ||
  { tail -30 "$work/build.log"; exit 1; }
python3 -m venv --system-site-packages "$work/venv"
"$work/venv/bin/pip" install -q --no-deps --no-index "$work"/wheel/igev_ext-*.whl >"$work/install.log" 2>&1 ||
  { tail -30 "$work/install.log"; exit 1; }
cd "$work"
"$work/venv/bin/python" - <<'PYEOF'
import igev_ext, torch
assert igev_ext.backend().active == "native", igev_ext.backend()
assert "site-packages" in igev_ext.__file__, igev_ext.__file__
left, right = torch.randn(1, 8, 3, 9), torch.randn(1, 8, 3, 9)
torch.testing.assert_close(igev_ext.gwc_volume(left, right, 5, 4), igev_ext.reference.gwc_volume(left, right, 5, 4))
from igev_ext.compat.igev_stereo import Combined_Geo_Encoding_Volume  # noqa: F401  (subpackages installed)
print("check_wheel: installed wheel imports from", igev_ext.__file__, "and runs native")
PYEOF
"$work/venv/bin/igev" bench --quick --ops gwc_volume >/dev/null
"$work/venv/bin/igev" train --help >/dev/null  # the igevpp.training subpackage is in the wheel
echo "check_wheel: igev console command works"
