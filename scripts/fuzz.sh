#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Fuzzes every sensor decoder with libFuzzer (clang, with ASan + UBSan) for SECONDS (default 60).
#   scripts/fuzz.sh [SECONDS] [--junitxml FILE]
# Seeds come from the real captures in ../shared/data (when present) and the example frame in
# docs/protocol.md. Crashes are kept in build-fuzz/crashes/. Exits non-zero on any finding.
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

dir=build-fuzz
mkdir -p "$dir"
CXX=clang++ cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DMICROCAP_FUZZ=ON \
  -DMICROCAP_SANITIZE=ON -DMICROCAP_PYTHON=OFF -DMICROCAP_TESTS=OFF -DMICROCAP_BENCH=OFF \
  >"$dir/configure.log" 2>&1 || { cat "$dir/configure.log" >&2; exit 1; }
out=$(ninja -C "$dir" --quiet decoder_fuzzer 2>&1) || { echo "$out" >&2; exit 1; }
case "$out" in *"no work to do"*) ;; *) [ -z "$out" ] || echo "$out" ;; esac

corpus=$dir/corpus
mkdir -p "$corpus" "$dir/crashes"
# The first input byte picks the protocol (index in microcap::protocols(): 0 microcap, 1 xbus,
# 2 bno08x-rvc, 3 slimevr).
shared=../shared/data/xsens_xbus
for t in testdata1 testdata5; do
  [ -f "$shared/$t/output.bin" ] && { printf '\001'; cat "$shared/$t/output.bin"; } >"$corpus/xbus-$t"
done
example=$(sed -n 's/^Example frame: `\(.*\)`$/\1/p' docs/protocol.md)
{ printf '\000'; for b in $example; do printf "\\x$b"; done; } >"$corpus/microcap-example"

echo "fuzzing the decoders for ${seconds}s"
status=0
"$dir/tests/fuzz/decoder_fuzzer" -max_total_time="$seconds" -max_len=4096 -print_final_stats=1 \
  -artifact_prefix="$dir/crashes/" "$corpus" >"$dir/fuzz.log" 2>&1 || status=$?
grep -E "^stat::number_of_executed_units|Done [0-9]+ runs" "$dir/fuzz.log" || true
if ((status)); then
  tail -40 "$dir/fuzz.log" >&2
  echo "fuzz: the decoder fuzzer found a problem; the input is in $dir/crashes/" >&2
fi
if [ -n "$junit" ]; then
  mkdir -p "$(dirname "$junit")"
  failure=""
  ((status)) && failure="<failure message=\"crash or sanitizer report, see $dir/fuzz.log\"/>"
  printf '<testsuite name="fuzz"><testcase classname="fuzz" name="decoder_fuzzer_%ss">%s</testcase></testsuite>\n' \
    "$seconds" "$failure" >"$junit"
fi
exit "$status"
