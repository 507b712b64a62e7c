#!/usr/bin/env bash
# Run the test suite. pytest's exit code 5 ("no tests collected") is a failure, not a pass.
set -uo pipefail
VENV="${VENV:-.venv}"
"$VENV/bin/python" -m pytest "$@"
rc=$?
if [ $rc -eq 5 ]; then
  echo "test: pytest collected no tests - failing" >&2
  exit 1
fi
exit $rc
