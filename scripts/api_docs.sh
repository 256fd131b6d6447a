#!/usr/bin/env bash
# The API reference, generated from the docstrings by pdoc (the `docs` extra): HTML in DIR (default docs/api).
# Any warning (an unresolvable annotation, a broken docstring) fails the build: CI runs this through
# tests/test_api_docs.py.
# Usage: bash scripts/api_docs.sh [DIR]
set -euo pipefail
python -W error -m pdoc roscom_opt --docformat restructuredtext -o "${1:-docs/api}"
