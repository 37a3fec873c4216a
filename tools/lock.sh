#!/usr/bin/env bash
# Regenerate requirements-lock.txt: resolve the project with its dev extras (which include the
# export extras) in a fresh venv, from pyproject.toml alone, and freeze every package.
# Usage (repository root): bash tools/lock.sh
set -euo pipefail
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install -q --upgrade pip
"$tmp/venv/bin/pip" install -q -e '.[dev]'
{
  echo "# Every package of the resolved environment (pip constraints file), for python $(
    "$tmp/venv/bin/python" -c 'import platform; print(platform.python_version())') on $(uname -m)."
  echo "# Installed through: pip install -c requirements-lock.txt -e '.[dev]'"
  echo "# Regenerate (after changing dependencies in pyproject.toml): bash tools/lock.sh"
  "$tmp/venv/bin/pip" freeze --exclude-editable | LC_ALL=C sort -f
} > requirements-lock.txt
echo "wrote requirements-lock.txt ($(grep -vc '^#' requirements-lock.txt) packages)"
