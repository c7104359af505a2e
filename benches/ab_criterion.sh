#!/usr/bin/env bash
# Before/after criterion comparison on a shared, noisy machine: two already built bench
# binaries of benches/step.rs (`cargo bench --bench step --no-run` on each commit, then copy
# target/release/deps/step-*), run alternately ROUNDS times, pinned to one core, with their own
# criterion directories. Prints "round label benchmark value unit"; take the medians per row.
#
#   benches/ab_criterion.sh BEFORE_BINARY AFTER_BINARY ['^(step/|stage/)'] [ROUNDS]
set -euo pipefail
before=$1 after=$2 filter=${3:-'^(step/(qr|riccati)|scaling/(qr|riccati)/(10|100))$'} rounds=${4:-3}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for r in $(seq "$rounds"); do
  for label in before after; do
    bin=$before
    [ "$label" = after ] && bin=$after
    CRITERION_HOME="$work/$label" taskset -c 1 "$bin" --bench "$filter" \
      --warm-up-time 1 --measurement-time 3 --noplot 2>/dev/null |
      awk -v l="$label" -v r="$r" '/^[a-z_]+\/[a-z_0-9\/]+/ {n=$1} /time:/ {print r, l, n, $4, $5}'
  done
done
