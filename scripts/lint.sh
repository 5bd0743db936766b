#!/usr/bin/env bash
# Lint (ruff) and type-check (mypy) with the settings in pyproject.toml, using ./.venv.
#   bash scripts/lint.sh            ruff on the whole tree, mypy on pyproject's [tool.mypy] files
#   bash scripts/lint.sh FILE...    both on the given files only
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -gt 0 ]; then
  .venv/bin/ruff check "$@"
  python_files=()
  for file in "$@"; do
    case "$file" in *.py) python_files+=("$file") ;; esac
  done
  .venv/bin/mypy "${python_files[@]}"
else
  .venv/bin/ruff check .
  .venv/bin/mypy
fi
