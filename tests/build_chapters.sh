#!/usr/bin/env bash
# Strict build of a few chapters (also ones not yet in _toc.yml), into a private output folder:
#   BKEDIFF_PROFILE=ci tests/build_chapters.sh book/20_conwip_line.md book/21_wip_forecasting.md
# It writes a temporary toc holding the intro and the given chapters; warnings fail it, as in CI.
set -euo pipefail
cd "$(dirname "$0")/.."
name=$(basename "${1%.md}")
tmp=$(mktemp -d /tmp/jb_${name}_XXXX)
{
  echo "format: jb-book"
  echo "root: book/00_intro"
  echo "chapters:"
  for f in "$@"; do echo "  - file: ${f%.md}"; done
} > "$tmp/toc.yml"
BKEDIFF_PROFILE=${BKEDIFF_PROFILE:-ci} BKEDIFF_PROGRESS=0 .venv/bin/jupyter-book build . --all -W -n --keep-going \
  --toc "$tmp/toc.yml" --path-output "$tmp" && echo "strict build OK: $tmp/_build/html"
