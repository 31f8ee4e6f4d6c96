#!/usr/bin/env bash
# The paper's study on one machine: `sketchify study` with its arguments (docs/study.md).
# Usage: examples/study.sh OUT [--size smoke|default|full] [--workers N] [--annotate DIR]
# Rerun the same command after a kill: finished stages are skipped, the others resume.
set -euo pipefail
out="${1:?usage: $0 OUT [--size smoke|default|full] [sketchify study options]}"
shift
exec sketchify study "$out" "$@"
