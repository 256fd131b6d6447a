#!/usr/bin/env bash
# The API reference, generated from the docstrings by pdoc (the `docs` extra): HTML in DIR (default docs/api).
# Any warning (an unresolvable annotation, a broken docstring) fails the build: CI runs this through
# tests/test_api_docs.py.
# Usage: bash scripts/api_docs.sh [DIR]
set -euo pipefail
# Every module by name (a package's __all__ would otherwise hide the modules it does not list), but
# those a package's __all__ lists already: pdoc adds them with their package.
MODULES=$(python -c "
import importlib, pkgutil, roscom_opt
names = ['roscom_opt'] + sorted(m.name for m in pkgutil.walk_packages(roscom_opt.__path__, 'roscom_opt.'))
listed = lambda name: name.rpartition('.')[2] in getattr(importlib.import_module(name.rpartition('.')[0]), '__all__', ())
print(' '.join(n for n in names if n == 'roscom_opt' or not listed(n)))")
# shellcheck disable=SC2086
python -W error -m pdoc $MODULES --docformat restructuredtext -o "${1:-docs/api}"
