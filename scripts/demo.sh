#!/usr/bin/env bash
# The main job on the bundled sample data: acquire -> fit -> layered profile ->
# precompute -> render; outputs (plots, materials, renders, summary.md) go to out/.
source "$(dirname "$0")/_venv.sh"
.venv/bin/layerlux demo --out out "$@"
