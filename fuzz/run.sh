#!/usr/bin/env bash
# Runs every fuzz target for SECONDS (default 20) from its committed seed corpus, two at a time,
# and prints each target's executions. New inputs go to a scratch corpus, never into
# fuzz/corpus; a crash leaves its input in fuzz/artifacts/TARGET/ and fails the script.
#   bash fuzz/run.sh [SECONDS] [TARGET ...]
# FUZZ_SEED fixes libFuzzer's seed (CI: 1, so that its short runs replay a prefix of runs made
# and checked here); unset, every run explores afresh.
set -uo pipefail
cd "$(dirname "$0")"
secs=${1:-20}
shift || true
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --version 0.13.2
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  mapfile -t targets < <(cargo +nightly fuzz list)
fi
if [ $# -eq 0 ]; then
  cargo +nightly fuzz build
else
  for t in "${targets[@]}"; do cargo +nightly fuzz build "$t"; done
fi
work=$(mktemp -d /tmp/visor-fuzz-work.XXXXXX)
trap 'rm -rf "$work"' EXIT
run_one() {
  local t=$1
  mkdir -p "$work/$t"
  # -timeout: no input may take 10 s; -rss_limit_mb: no allocation sized by an unchecked length.
  cargo +nightly fuzz run "$t" "$work/$t" "corpus/$t" -- \
    -max_total_time="$secs" -timeout=10 -rss_limit_mb=2048 -max_len=65536 -print_final_stats=1 \
    ${FUZZ_SEED:+-seed=$FUZZ_SEED} \
    >"$work/$t.log" 2>&1
  local rc=$?
  local execs
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$work/$t.log" | tail -1)
  if [ $rc -eq 0 ]; then
    echo "$t: ${execs:-?} executions in ${secs} s, no crash"
  else
    echo "$t: FAILED (exit $rc) after ${execs:-?} executions; see fuzz/artifacts/$t/"
    grep -E "panicked|ERROR|SUMMARY" "$work/$t.log" | head -5
  fi
  return $rc
}
status=0
pids=()
for t in "${targets[@]}"; do
  run_one "$t" &
  pids+=($!)
  if [ ${#pids[@]} -ge 2 ]; then
    wait "${pids[0]}" || status=1
    pids=("${pids[@]:1}")
  fi
done
for p in "${pids[@]}"; do wait "$p" || status=1; done
exit $status
