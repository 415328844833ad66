#!/usr/bin/env bash
# Set up everything btfrig needs on a fresh Debian 12 machine: system libraries
# (libLLVM 19 for Mitsuba's LLVM variants, Chromium for the report check), a
# virtual environment in .venv with the package installed editable, and the
# separate numpy<2 environment that the reference Bonn BTF reader needs.
# Safe to run again: each step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
need_apt=()
ldconfig -p 2>/dev/null | grep -q 'libLLVM-19\|libLLVM.so.19' || need_apt+=(libllvm19)
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "setup: apt-get install ${need_apt[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
  .venv/bin/pip install -q --upgrade pip
fi
stamp=.venv/.btfrig-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: pip install -e .[test]"
  .venv/bin/pip install -q -e ".[test]"
  touch "$stamp"
fi
# btf-extractor (the public reader of Bonn .btf files) needs numpy<2: own venv.
if [ ! -x .venv-btfx/bin/python ]; then
  echo "setup: btf-extractor reference reader in .venv-btfx"
  python3 -m venv .venv-btfx
  .venv-btfx/bin/pip install -q --upgrade pip
  .venv-btfx/bin/pip install -q "numpy<2" "cython<0.30" poetry-core setuptools wheel
  .venv-btfx/bin/pip install -q --no-build-isolation btf-extractor || echo "setup: warning: btf-extractor failed to install; its tests will be skipped"
fi
