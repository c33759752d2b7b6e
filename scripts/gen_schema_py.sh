#!/usr/bin/env bash
# Regenerates the Python flatbuffers bindings of the .dvo schema (committed under converter/dvo/fb/).
# Run after changing runtime/schema/dvo_model.fbs; needs flatc (Debian: flatbuffers-compiler),
# the same major version as python3-flatbuffers (2.0.8 here).
set -euo pipefail
top=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$top"
command -v flatc >/dev/null || { echo "gen_schema_py: flatc not found (apt-get install flatbuffers-compiler)" >&2; exit 1; }
rm -rf converter/dvo/fb
flatc --python -o converter runtime/schema/dvo_model.fbs
echo "gen_schema_py: $(ls converter/dvo/fb/*.py | wc -l) files in converter/dvo/fb ($(flatc --version))"
