#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Runs the benchmarks on one core (taskset), each beside its baseline measured in the same run.
#   scripts/bench.sh [extra Google Benchmark flags, e.g. --benchmark_filter=FK]
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
pin=()
command -v taskset >/dev/null && pin=(taskset -c 0)
for bench in build/bench/bench_*; do
  [ -x "$bench" ] || continue
  [ "$(basename "$bench")" = bench_udp ] && continue  # not a Google Benchmark program: below
  echo "=== $(basename "$bench")"
  # Medians of 3 repetitions: one run on a shared 2-core machine is too noisy to quote.
  "${pin[@]}" "$bench" --benchmark_min_time=0.5 --benchmark_repetitions=3 \
    --benchmark_report_aggregates_only=true "$@"
done

# Sustained streaming over UDP, with its bare-socket baseline (MICROCAP_BENCH_UDP_SECONDS per phase).
echo "=== bench_udp"
"${pin[@]}" build/bench/bench_udp "${MICROCAP_BENCH_UDP_SECONDS:-60}"
