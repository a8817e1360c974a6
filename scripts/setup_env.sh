#!/usr/bin/env bash
# Make the project's Python environments from nothing, or do nothing when they are up to date.
#
#   scripts/setup_env.sh [main|bpy42|farm|all]     (default: all)
#
#   main  -> .venv        from requirements.txt        (bpy 5.0.1: the product, the tests, the demo)
#   bpy42 -> .venv-bpy42  from requirements-bpy42.txt  (bpy 4.2 LTS: the Blender tests again)
#   farm  -> .venv        plus requirements-farm.txt    (Ray, optional: python -m flowmdm_blender.farm)
#
# Each environment records the hash of its requirements file (and of the Python that made it) in
# .requirements.sha256; a matching stamp means "already satisfied", so repeated runs cost nothing.
# torch is pinned to 2.13.0: where pip is configured with a local CPU wheel (find-links) it takes
# that one, so no multi-GB CUDA build is downloaded. Elsewhere see the README, section "Install".
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
PYTHON=${PYTHON:-python3.11}

if ! command -v "$PYTHON" >/dev/null 2>&1; then
  echo "setup_env: $PYTHON not found. bpy wheels for Blender 4.2-5.0 exist only for Python 3.11;" >&2
  echo "           install Python 3.11 (e.g. apt-get install python3.11 python3.11-venv) or set PYTHON=..." >&2
  exit 1
fi

# The two files must differ only in their bpy line.
if ! diff <(grep -Ev '^(#|bpy==|$)' requirements.txt) <(grep -Ev '^(#|bpy==|$)' requirements-bpy42.txt) >/dev/null; then
  echo "setup_env: requirements.txt and requirements-bpy42.txt differ in more than bpy; keep them in step:" >&2
  diff <(grep -Ev '^(#|bpy==|$)' requirements.txt) <(grep -Ev '^(#|bpy==|$)' requirements-bpy42.txt) >&2 || true
  exit 1
fi

make_env() {
  local venv=$1 requirements=$2
  local stamp="$venv/.requirements.sha256"
  local want
  want=$( { sha256sum "$requirements"; "$PYTHON" -c 'import sys; print(sys.version)'; } | sha256sum | cut -d' ' -f1)
  if [[ -x "$venv/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
    echo "setup_env: $venv is up to date ($requirements)"
    return
  fi
  local start=$SECONDS
  if [[ ! -x "$venv/bin/python" ]]; then
    echo "setup_env: creating $venv with $("$PYTHON" --version)"
    "$PYTHON" -m venv "$venv"
  fi
  echo "setup_env: installing $requirements into $venv"
  "$venv/bin/python" -m pip install --quiet --requirement "$requirements"
  "$venv/bin/python" -m pip check
  echo "$want" > "$stamp"
  echo "setup_env: $venv ready in $((SECONDS - start)) s ($(du -sh "$venv" | cut -f1))"
}

# Optional extras on top of an environment made by make_env, with their own stamp beside its.
add_requirements() {
  local venv=$1 requirements=$2
  local stamp="$venv/.${requirements%.txt}.sha256"
  local want
  want=$( { sha256sum "$requirements"; "$venv/bin/python" -c 'import sys; print(sys.version)'; } | sha256sum | cut -d' ' -f1)
  if [[ -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
    echo "setup_env: $venv has $requirements"
    return
  fi
  local start=$SECONDS
  echo "setup_env: installing $requirements into $venv"
  "$venv/bin/python" -m pip install --quiet --requirement "$requirements"
  "$venv/bin/python" -m pip check
  echo "$want" > "$stamp"
  echo "setup_env: $requirements ready in $((SECONDS - start)) s"
}

case "${1:-all}" in
  main)  make_env .venv requirements.txt ;;
  bpy42) make_env .venv-bpy42 requirements-bpy42.txt ;;
  farm)  make_env .venv requirements.txt; add_requirements .venv requirements-farm.txt ;;
  all)   make_env .venv requirements.txt; add_requirements .venv requirements-farm.txt
         make_env .venv-bpy42 requirements-bpy42.txt ;;
  *)     echo "usage: scripts/setup_env.sh [main|bpy42|farm|all]" >&2; exit 2 ;;
esac
