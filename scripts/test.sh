#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Runs every test suite: C++ (ctest, release and ASan+UBSan builds), Python (pytest with the
# system python3) and Blender (pytest inside `blender -b --factory-startup`), on Debian 12's
# Blender 3.4, on Blender 4.3 from a Debian 13 root (scripts/blender43.sh) and on Blender 5.x
# from a Debian sid root (scripts/blender5.sh), the main job
# (scripts/demo.sh) and a short fuzzing run. Sets up first.
# MICROCAP_SKIP_BLENDER43=1 skips the 4.3 and 5.x suites for a quick local run,
# MICROCAP_SKIP_BLENDER5=1 only the 5.x one (Debian sid, scripts/blender5.sh).
# Exits non-zero if any suite fails; the last line sums the test cases of all suites.
set -uo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

setup_started=$SECONDS
scripts/setup.sh --packages || exit 1
# The Blender 4.3 and 5.x roots download and unpack (network and disk) while the builds below
# compile; their suites wait for them (a lock in blender43.sh) and report any failure there.
mkdir -p build
trap 'kill $(jobs -p) 2>/dev/null' EXIT  # no root maker outlives a run that stopped early
if [ "${MICROCAP_SKIP_BLENDER43:-}" != 1 ]; then
  scripts/blender43.sh root >build/root-blender43.log 2>&1 &
  [ "${MICROCAP_SKIP_BLENDER5:-}" = 1 ] || scripts/blender5.sh root >build/root-blender5.log 2>&1 &
fi
scripts/setup.sh --sanitize || exit 1
echo "--- setup (packages, release and sanitized builds): $((SECONDS - setup_started)) s"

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
  local started=$SECONDS
  if ! "$@"; then failed_suites+=("$name"); fi
  echo "--- $name: $((SECONDS - started)) s"  # where CI's time goes
}

# The Python suites run on one worker per core (pytest-xdist): most of their time is Python and
# numpy on one thread, and the real-time tests (a tracker held for 60 s) wait, not work.
pytest_workers=(-n "$(nproc)" --dist loadgroup)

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
  "${pytest_workers[@]}" tests/python --junitxml="$results/python-sanitize.xml"
run_suite "Python tests" "$results/python.xml" env PYTHONPATH="$root/build/python" /usr/bin/python3 -m pytest -q -rs \
  -p no:cacheprovider "${pytest_workers[@]}" tests/python --junitxml="$results/python.xml"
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

# Blender 5.x from a Debian sid root (scripts/blender5.sh). sid moves: when the root or its
# Blender cannot be had today (setup exits 3 and says why) the suite is skipped, not failed; a
# root that exists and fails its tests fails.
blender5_suite() {  # report
  local report=$1 status=0
  scripts/blender5.sh setup || status=$?
  if ((status == 3)); then
    echo "Blender 5 tests: SKIPPED: no Debian sid root with an installable Blender today (why: above)"
    printf '<testsuite name="blender5" tests="1" skipped="1"><testcase classname="blender5" name="sid_root"><skipped message="no Debian sid root with an installable Blender today"/></testcase></testsuite>\n' >"$report"
    return 0
  fi
  ((status == 0)) || return "$status"
  scripts/blender5.sh test --junitxml "/src/$report"
}
if [ "${MICROCAP_SKIP_BLENDER5:-}" = 1 ] || [ "${MICROCAP_SKIP_BLENDER43:-}" = 1 ]; then
  echo
  echo "=== Blender 5 tests: SKIPPED because MICROCAP_SKIP_BLENDER5=1 or MICROCAP_SKIP_BLENDER43=1 (CI always runs them)"
else
  run_suite "Blender 5 tests (Debian sid root, scripts/blender5.sh)" "$results/blender5.xml" \
    blender5_suite "$results/blender5.xml"
fi

echo
if ((${#failed_suites[@]})); then
  echo "microcap tests: FAILED suites: ${failed_suites[*]}"
else
  echo "microcap tests: all suites passed"
fi
/usr/bin/python3 scripts/summarize_tests.py "${reports[@]}"
((${#failed_suites[@]} == 0))
