#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Runs every test suite: C++ (ctest, release and ASan+UBSan builds), Python (pytest with the
# system python3) and Blender (pytest inside `blender -b --factory-startup`), on Debian 12's
# Blender 3.4 and on Blender 4.3 from a Debian 13 root (scripts/blender43.sh). Sets up first.
# MICROCAP_SKIP_BLENDER43=1 skips the 4.3 suite for a quick local run.
# Exits non-zero if any suite fails; the last line sums the test cases of all suites.
set -uo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

scripts/setup.sh --sanitize || exit 1

results=build/test-results
rm -rf "$results"
mkdir -p "$results"
failed_suites=()

run_suite() {  # name, command...
  local name=$1; shift
  echo
  echo "=== $name"
  if ! "$@"; then failed_suites+=("$name"); fi
}

run_suite "C++ tests" ctest --test-dir build --output-on-failure -j2 --output-junit "$root/$results/cpp.xml"
run_suite "C++ tests, ASan + UBSan" env ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 \
  UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
  ctest --test-dir build-sanitize --output-on-failure -j2 --output-junit "$root/$results/cpp-sanitize.xml"
run_suite "Python tests" env PYTHONPATH="$root/build/python" /usr/bin/python3 -m pytest -q \
  -p no:cacheprovider tests/python --junitxml="$results/python.xml"
run_suite "Blender $(blender --version 2>/dev/null | head -1 | cut -d' ' -f2) tests" \
  blender -b --factory-startup --python-exit-code 1 --python tests/blender/run_in_blender.py -- \
  --build "$root/build/python" --junitxml "$results/blender.xml" tests/blender

if [ "${MICROCAP_SKIP_BLENDER43:-}" = 1 ]; then
  echo
  echo "=== Blender 4.3 tests: SKIPPED because MICROCAP_SKIP_BLENDER43=1 (CI always runs them)"
else
  run_suite "Blender 4.3 tests (Debian 13 root, scripts/blender43.sh)" \
    scripts/blender43.sh test --junitxml /src/$results/blender43.xml
fi

echo
if ((${#failed_suites[@]})); then
  echo "microcap tests: FAILED suites: ${failed_suites[*]}"
else
  echo "microcap tests: all suites passed"
fi
/usr/bin/python3 scripts/summarize_tests.py "$results"/*.xml
((${#failed_suites[@]} == 0))
