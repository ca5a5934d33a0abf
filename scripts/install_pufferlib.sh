#!/usr/bin/env bash
# Installs PufferLib 3.0.0 (for carpool.puffer and its trainer example) into the environment
# of PYTHON, from PyPI, leaving numpy, gymnasium and torch as they are.
#
#   bash scripts/install_pufferlib.sh .venv/bin/python     # what `make puffer` / `make .venv` run
#
# Why not `pip install pufferlib`: 3.0.0 is on PyPI as an sdist only, and
#   * its setup.py downloads raylib and box2d from GitHub for its Ocean envs, unless NO_OCEAN=1,
#     and with NO_OCEAN=1 it fails on a NameError (c_extension_paths is used but not defined);
#   * its metadata pins numpy<2, gymnasium<=0.29.1, gym<=0.23, pettingzoo<=1.24.1 and shimmy,
#     which carpool's environment (numpy 2, gymnasium 1.2, Ray 2.61) cannot have. The modules
#     carpool uses (pufferlib, pufferlib.vector, pufferlib.pufferl) import only numpy,
#     gymnasium, gym (for its spaces), psutil, torch, rich, rich_argparse and pyro (the
#     trainer's sweeps), and work with numpy 2.4 / gymnasium 1.2.2 (tests/puffer/test_puffer.py).
#   * gym, the old package, is unmaintained, and its mere presence makes stable-baselines3
#     print a deprecation notice at every import; PufferLib imports it in one place only
#     (pufferlib/spaces.py, for tuples of both libraries' space classes). So gym is not
#     installed, and that import falls back to gymnasium (a second patch, below).
# So: those imports from PyPI; the sdist fetched by pip (hash-checked; its metadata step fails on
# that NameError, and --no-clean keeps the unpacked source); the one line fixed; then built
# without the Ocean envs and without dependencies against the environment's own torch
# (--no-build-isolation: else pip fetches a second torch). The build compiles PufferLib's
# torch C++ extension (pufferlib._C, the trainer's advantage kernel; CPU only without nvcc):
# a C++ compiler and the Python headers are needed; ~1.5-2 min on 2 cores.
set -euo pipefail

PY=${1:?usage: install_pufferlib.sh PYTHON}
# Absolute (the checks run in a temporary folder), keeping a venv's python as named.
if [[ "$PY" == */* ]]; then PY="$(cd "$(dirname "$PY")" && pwd)/$(basename "$PY")"; fi
VERSION=3.0.0
SHA256=7df3a3e3f5f894d78d2a1f5374097890aec01473183e748abefe4f3faa10eaa9
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

"$PY" -m pip install 'psutil>=5.9' 'rich>=13' 'rich-argparse>=1.4' 'pyro-ppl>=1.9'

# Already there? (Run in $work: importing pufferlib makes a `resources` symlink in the cwd.)
check='import importlib.metadata as m, sys; assert m.version("pufferlib") == sys.argv[1]
import pufferlib.vector, pufferlib.pufferl  # pufferl imports torch, then pufferlib._C'
if (cd "$work" && "$PY" -c "$check" "$VERSION") >/dev/null 2>&1; then
    echo "pufferlib $VERSION is already installed for $PY"
    exit 0
fi

mkdir "$work/tmp"
printf 'pufferlib==%s --hash=sha256:%s\n' "$VERSION" "$SHA256" > "$work/requirements.txt"
if TMPDIR="$work/tmp" NO_OCEAN=1 "$PY" -m pip install --no-clean --no-deps --no-build-isolation \
        --ignore-installed -r "$work/requirements.txt" > "$work/fetch.log" 2>&1; then
    echo "install_pufferlib.sh: pip built pufferlib $VERSION unpatched; expected it to fail (see the script)" >&2
    exit 1
fi
src=$(find "$work/tmp" -maxdepth 2 -type d -path '*/pip-install-*/pufferlib_*' | head -n 1)
if [[ -z "$src" ]] || ! grep -q "NameError: name 'c_extension_paths'" "$work/fetch.log"; then
    cat "$work/fetch.log" >&2
    echo "install_pufferlib.sh: pip did not fetch and unpack pufferlib $VERSION as expected (log above)" >&2
    exit 1
fi
grep -qx 'c_extensions = \[\]' "$src/setup.py"
sed -i 's/^c_extensions = \[\]$/c_extensions = []\nc_extension_paths = []/' "$src/setup.py"
# gym out: its one import in PufferLib's core falls back to gymnasium (the space tuples then
# hold gymnasium's classes twice, which isinstance checks take as they are).
grep -qx 'import gym' "$src/pufferlib/spaces.py"
sed -i 's/^import gym$/try:\n    import gym\nexcept ImportError:  # carpool installs no gym (see install_pufferlib.sh)\n    import gymnasium as gym/' "$src/pufferlib/spaces.py"
NO_OCEAN=1 "$PY" -m pip install --no-deps --no-build-isolation "$src"
(cd "$work" && "$PY" -c "$check" "$VERSION" 2>/dev/null) && echo "pufferlib $VERSION installed for $PY"
