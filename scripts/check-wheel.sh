#!/usr/bin/env bash
# Installs a built wheel into a fresh virtual environment outside the checkout and runs the CLI from it.
set -euo pipefail
wheel="$(realpath "$1")"
case "$(basename "$wheel")" in
  *-manylinux*) ;;
  *) echo "check-wheel: $wheel has no manylinux platform tag" >&2; exit 1 ;;
esac
if ! python3 -m zipfile -l "$wheel" | grep -q "dist-info/licenses/LICENSE"; then
  echo "check-wheel: $wheel carries no LICENSE" >&2; exit 1
fi
scratch="$(mktemp -d)"
trap 'rm -rf "$scratch"' EXIT
python3 -m venv "$scratch/venv"
"$scratch/venv/bin/python" -m pip install -q "$wheel"
cd "$scratch"
lm="$scratch/venv/bin/lensmotion"
"$lm" --version
"$lm" design parabolic --exposure-s 0.3 --displacement 250 --segments 14 --save program.json --json >/dev/null
"$lm" simulate-lens program.json --seed 1 --json >/dev/null
"$lm" sweep --example > sweep.toml
"$lm" sweep sweep.toml --workers 0 --json --out sweep-out >/dev/null
"$scratch/venv/bin/python" - <<'PY'
import importlib.util, lensmotion
assert importlib.util.find_spec("distributed") is None, "Dask is an extra, not a dependency"
assert importlib.util.find_spec("yaml") is None, "pyyaml is an extra, not a dependency"
import numpy as np
from lensmotion import native_rl
from lensmotion.restoration import deconvolve
assert native_rl.available(), "the wheel lacks the native deblurring library"
blurred = np.random.default_rng(0).random((40, 60)).astype(np.float32) + 0.1
assert deconvolve(blurred, np.ones((5, 5)), num_iter=3).parameters["engine"] == "boxes"
print("check-wheel: lensmotion", lensmotion.__version__, "runs from", lensmotion.__file__)
PY
