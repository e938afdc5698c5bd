#!/usr/bin/env bash
# A fuzzing campaign: each named target (default: all) in turn, one process, lowest priority,
# for RUNS executions or SECONDS seconds, whichever comes first, from corpus/<target>/ (a
# gitignored scratch folder seeded from seeds/<target>/ and kept between campaigns). Logs go to
# logs/<target>.log, crashes to artifacts/<target>/. Usage: fuzz/campaign.sh [target...]
# Environment: SECONDS_PER_TARGET (600), RUNS (1000000), CARGO_TARGET_DIR (fuzz/target).
set -euo pipefail
cd "$(dirname "$0")"
SECS=${SECONDS_PER_TARGET:-600}
RUNS=${RUNS:-1000000}
targets=("$@")
[ ${#targets[@]} -gt 0 ] || mapfile -t targets < <(cargo +nightly fuzz list)
mkdir -p logs
nice -n 19 cargo +nightly fuzz build -a >/dev/null
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t" "artifacts/$t"
  cp -n "seeds/$t"/* "corpus/$t/"
  start=$(date +%s)
  set +e
  nice -n 19 cargo +nightly fuzz run -a "$t" "corpus/$t" -- -runs="$RUNS" -max_total_time="$SECS" \
    -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 >"logs/$t.log" 2>&1
  rc=$?
  set -e
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "logs/$t.log" | grep -o '[0-9]*$' || echo "?")
  echo "$t: exit $rc, $execs executions, $(( $(date +%s) - start )) s, artifacts: $(ls "artifacts/$t" | wc -l)"
done
