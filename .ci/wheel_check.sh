#!/usr/bin/env bash
# Wheel check: build the wheel, install it in a fresh venv (pins from constraints.txt) and run
# `springgraph simulate` and two short `springgraph solve` runs from a folder outside the checkout,
# so the shipped configs (default rig YAML) and the shipped DFN must come from the installed wheel.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d "${TMPDIR:-/tmp}/springgraph-wheel.XXXXXX")"
trap 'rm -rf "$work"' EXIT
unset PYTHONPATH
start=$SECONDS

# build from a clean copy of the working tree: a stale build/ folder would leak removed modules into the wheel
mkdir "$work/src"
tar -C "$repo" --exclude=./.git --exclude=./build --exclude=./dist --exclude='*.egg-info' --exclude=__pycache__ \
    --exclude=.pytest_cache -cf - . | tar -C "$work/src" -xf -
(cd "$work/src" && python -m pip wheel -q --no-deps -w "$work/dist" .)
python -m venv "$work/venv"
py="$work/venv/bin/python"
"$py" -m pip install -q -c "$repo/constraints.txt" "$work"/dist/springgraph-*.whl
echo "wheel check: built and installed in $((SECONDS - start)) s"

cd "$work"
mkdir run && cd run
sg="$work/venv/bin/springgraph"

# the package, its configs and its model come from the venv, not from the checkout
rig_yaml="$("$py" -c 'from springgraph.resources import config_path; print(config_path("rig.yaml"))')"
model_pt="$("$py" -c 'from springgraph.training import default_model_path; print(default_model_path())')"
for f in "$rig_yaml" "$model_pt"; do
    case "$f" in
        "$work/venv/"*) ;;
        *) echo "wheel check: $f is not inside the fresh venv" >&2; exit 1 ;;
    esac
done
"$py" -c 'import springgraph.resources as r; [r.read_config_text(n) for n in ("rig.yaml", "rig_beam.yaml", "rig_decoupled.yaml", "solve.yaml", "train.yaml")]'

"$sg" simulate --pattern C --seconds 4 --seed 1 --out sim/ --no-progress > simulate.json
for f in base.tum camera.tum truth.json truth.npz; do test -s "sim/$f"; done

# VO = camera truth subsampled to 30 Hz (the simulator writes 360 Hz)
awk '/^#/ {print; next} {if (n++ % 12 == 0) print}' sim/camera.tum > vo.tum

"$sg" solve --trajectory vo.tum --exact-rig "$rig_yaml" --gt sim/ --out solve_exact/ --no-plots
"$sg" solve --trajectory vo.tum --model "$model_pt" --out solve_dfn/
for f in base.tum camera.tum result.json residuals.npz metrics.json; do test -s "solve_exact/$f"; done
for f in base.tum camera.tum result.json residuals.npz trajectories.png residuals.png; do test -s "solve_dfn/$f"; done
echo "wheel check: passed in $((SECONDS - start)) s"
