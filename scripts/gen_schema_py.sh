#!/usr/bin/env bash
# Regenerates the Python flatbuffers bindings of the .dvo schema (committed under python/dvo/fb/: the
# schema's namespace dvo.fb inside the dvo package, whose own __init__.py flatc must not replace).
# Run after changing runtime/schema/dvo_model.fbs; needs flatc (Debian: flatbuffers-compiler),
# the same major version as python3-flatbuffers (2.0.8 here).
set -euo pipefail
top=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$top"
command -v flatc >/dev/null || { echo "gen_schema_py: flatc not found (apt-get install flatbuffers-compiler)" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
flatc --python -o "$tmp" runtime/schema/dvo_model.fbs
rm -rf python/dvo/fb
cp -r "$tmp/dvo/fb" python/dvo/fb
echo "gen_schema_py: $(ls python/dvo/fb/*.py | wc -l) files in python/dvo/fb ($(flatc --version))"
