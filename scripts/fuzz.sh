#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Fuzzes every libFuzzer harness (clang, with ASan + UBSan) for SECONDS (default 60): the sensor
# decoders (decoder_fuzzer) and the take reader (take_fuzzer). The harnesses run side by side,
# each for SECONDS, so the whole run takes about SECONDS however many there are.
#   scripts/fuzz.sh [SECONDS] [--junitxml FILE]
# Decoder seeds come from the real captures in ../shared/data (when present) and the example frame
# in docs/protocol.md; take seeds are small takes written by microcap.TakeWriter
# (tests/fuzz/make_take_seeds.py). Crashes are kept in build-fuzz/crashes/. Exits non-zero on any
# finding; the JUnit report has one test case per harness.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=60 junit=""
while (($#)); do
  case "$1" in
    --junitxml) junit=$2; shift 2 ;;
    *) seconds=$1; shift ;;
  esac
done
scripts/setup.sh

harnesses=(decoder_fuzzer take_fuzzer)
dir=build-fuzz
mkdir -p "$dir"
CXX=clang++ cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DMICROCAP_FUZZ=ON \
  -DMICROCAP_SANITIZE=ON -DMICROCAP_PYTHON=OFF -DMICROCAP_TESTS=OFF -DMICROCAP_BENCH=OFF \
  >"$dir/configure.log" 2>&1 || { cat "$dir/configure.log" >&2; exit 1; }
out=$(ninja -C "$dir" --quiet "${harnesses[@]}" 2>&1) || { echo "$out" >&2; exit 1; }
case "$out" in *"no work to do"*) ;; *) [ -z "$out" ] || echo "$out" ;; esac
mkdir -p "$dir/crashes"

# decoder_fuzzer: the first input byte picks the protocol (index in microcap::protocols():
# 0 microcap, 1 xbus, 2 bno08x-rvc, 3 slimevr, 4 vmc).
corpus=$dir/corpus
mkdir -p "$corpus"
shared=../shared/data/xsens_xbus
for t in testdata1 testdata5; do
  [ -f "$shared/$t/output.bin" ] && { printf '\001'; cat "$shared/$t/output.bin"; } >"$corpus/xbus-$t"
done
example=$(sed -n 's/^Example frame: `\(.*\)`$/\1/p' docs/protocol.md)
{ printf '\000'; for b in $example; do printf "\\x$b"; done; } >"$corpus/microcap-example"
# vmc: an OSC bundle of a frame as the simulator's performer sends it (a nested bundle around it).
PYTHONPATH=build/python /usr/bin/python3 -c '
import sys, numpy, microcap
from microcap import vmc_performer as v
sk = microcap.load_skeleton()
frame = v.Humanoid(sk).bundle(numpy.tile(numpy.float32([0, 0, 0, 1]), (len(sk), 1)), time_s=1.5)
sys.stdout.buffer.write(b"\004" + v.osc_bundle([frame]))' >"$corpus/vmc-frame"

# take_fuzzer: takes as the recorder writes them, from the Python package setup.sh just built.
take_corpus=$dir/corpus-take
mkdir -p "$take_corpus"
PYTHONPATH=build/python /usr/bin/python3 tests/fuzz/make_take_seeds.py "$take_corpus"

declare -A corpus_of=([decoder_fuzzer]=$corpus [take_fuzzer]=$take_corpus)
declare -A max_len_of=([decoder_fuzzer]=4096 [take_fuzzer]=32768)
declare -A pid_of status_of
echo "fuzzing ${harnesses[*]} for ${seconds}s"
for h in "${harnesses[@]}"; do
  "$dir/tests/fuzz/$h" -max_total_time="$seconds" -max_len="${max_len_of[$h]}" -timeout=10 \
    -print_final_stats=1 -artifact_prefix="$dir/crashes/$h-" "${corpus_of[$h]}" >"$dir/$h.log" 2>&1 &
  pid_of[$h]=$!
done
status=0
for h in "${harnesses[@]}"; do
  status_of[$h]=0
  wait "${pid_of[$h]}" || status_of[$h]=$?
  echo "$h: $(grep -E "^stat::number_of_executed_units" "$dir/$h.log" || echo 'no statistics')"
  if ((status_of[$h])); then
    status=1
    tail -40 "$dir/$h.log" >&2
    echo "fuzz: $h found a problem; the input is in $dir/crashes/$h-*" >&2
  fi
done
if [ -n "$junit" ]; then
  mkdir -p "$(dirname "$junit")"
  {
    printf '<testsuite name="fuzz" tests="%s">' "${#harnesses[@]}"
    for h in "${harnesses[@]}"; do
      failure=""
      ((status_of[$h])) && failure="<failure message=\"crash or sanitizer report, see $dir/$h.log\"/>"
      printf '<testcase classname="fuzz" name="%s_%ss">%s</testcase>' "$h" "$seconds" "$failure"
    done
    printf '</testsuite>\n'
  } >"$junit"
fi
exit "$status"
