#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Runs every test suite: C++ (ctest, release and ASan+UBSan builds), Python (pytest with the
# system python3) and Blender (pytest inside `blender -b --factory-startup`), on Debian 12's
# Blender 3.4 and on Blender 4.3 from a Debian 13 root (scripts/blender43.sh), the main job
# (scripts/demo.sh) and a short fuzzing run. Sets up first.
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
reports=()  # every report a suite should write: one that is missing counts as a failure

run_suite() {  # name, report, command...
  local name=$1 report=$2; shift 2
  reports+=("$report")
  echo
  echo "=== $name"
  if ! "$@"; then failed_suites+=("$name"); fi
}

run_suite "C++ tests" "$results/cpp.xml" ctest --test-dir build --output-on-failure -j2 --output-junit "$root/$results/cpp.xml"
run_suite "C++ tests, ASan + UBSan" "$results/cpp-sanitize.xml" env ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 \
  UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
  ctest --test-dir build-sanitize --output-on-failure -j2 --output-junit "$root/$results/cpp-sanitize.xml"
# The sanitized module runs in the system's (unsanitized) Python with the runtimes preloaded;
# leak checking is off there, since the interpreter itself keeps memory until exit.
sanitizer_runtimes="$(gcc -print-file-name=libasan.so) $(gcc -print-file-name=libubsan.so)"
run_suite "Python tests, ASan + UBSan" "$results/python-sanitize.xml" env LD_PRELOAD="$sanitizer_runtimes" \
  ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
  PYTHONPATH="$root/build-sanitize/python" /usr/bin/python3 -m pytest -q -rs -p no:cacheprovider \
  tests/python --junitxml="$results/python-sanitize.xml"
run_suite "Python tests" "$results/python.xml" env PYTHONPATH="$root/build/python" /usr/bin/python3 -m pytest -q -rs \
  -p no:cacheprovider tests/python --junitxml="$results/python.xml"
run_suite "Blender $(blender --version 2>/dev/null | head -1 | cut -d' ' -f2) tests" "$results/blender.xml" \
  blender -b --factory-startup --python-exit-code 1 --python tests/blender/run_in_blender.py -- \
  --build "$root/build/python" --junitxml "$results/blender.xml" tests/blender

# The main job from the README, as a newcomer runs it: it must write its three files.
main_job() {  # report
  local report=$1 status=0 started=$SECONDS failure=""
  scripts/demo.sh --force || status=$?
  ((status)) && failure="<failure message=\"scripts/demo.sh exited $status\"/>"
  printf '<testsuite name="main-job"><testcase classname="demo" name="scripts_demo_sh" time="%s">%s</testcase></testsuite>\n' \
    "$((SECONDS - started))" "$failure" >"$report"
  return "$status"
}
run_suite "The main job (scripts/demo.sh)" "$results/demo.xml" main_job "$results/demo.xml"

run_suite "Fuzzing the decoders and the take reader, 30 s each (scripts/fuzz.sh)" "$results/fuzz.xml" \
  scripts/fuzz.sh 30 --junitxml "$results/fuzz.xml"

if [ "${MICROCAP_SKIP_BLENDER43:-}" = 1 ]; then
  echo
  echo "=== Blender 4.3 tests: SKIPPED because MICROCAP_SKIP_BLENDER43=1 (CI always runs them)"
else
  run_suite "Blender 4.3 tests (Debian 13 root, scripts/blender43.sh)" "$results/blender43.xml" \
    scripts/blender43.sh test --junitxml /src/$results/blender43.xml
fi

echo
if ((${#failed_suites[@]})); then
  echo "microcap tests: FAILED suites: ${failed_suites[*]}"
else
  echo "microcap tests: all suites passed"
fi
/usr/bin/python3 scripts/summarize_tests.py "${reports[@]}"
((${#failed_suites[@]} == 0))
