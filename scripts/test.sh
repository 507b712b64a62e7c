#!/usr/bin/env bash
# Run the test suite. pytest's exit code 5 ("no tests collected") is a failure, not a pass.
# Tests run on QAM_TEST_WORKERS pytest-xdist workers (default: the machine's cores, at most 4; 1 = serial);
# tests/conftest.py keeps each module (and each shared mission fixture) on one worker.
set -uo pipefail
VENV="${VENV:-.venv}"
workers="${QAM_TEST_WORKERS:-$(nproc)}"
[ "$workers" -gt 4 ] && workers=4
xdist=()
[ "$workers" -gt 1 ] && xdist=(-n "$workers" --dist loadgroup)
"$VENV/bin/python" -m pytest "${xdist[@]}" "$@"
rc=$?
if [ $rc -eq 5 ]; then
  echo "test: pytest collected no tests - failing" >&2
  exit 1
fi
exit $rc
