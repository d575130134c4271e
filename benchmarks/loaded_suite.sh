#!/usr/bin/env bash
# The whole test suite on a busy machine: BUSY CPU-bound busy loops at niceness NICE beside
# it (default three at normal priority, 0: more runnable processes than a 2-core machine has
# cores, at the suite's own priority), RUNS times in a row. Prints one line per run (wall
# time, pytest's summary) and exits non-zero unless every run passed. Extra arguments go to
# pytest. BUSY=2 NICE=10 is the gentler load this script used to apply (a developer's laptop
# with a background build).
#
#     bash benchmarks/loaded_suite.sh            # 3 runs, the README's test command
#     RUNS=1 BUSY=3 NICE=0 bash benchmarks/loaded_suite.sh -x tests/sitl
set -uo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-3}
BUSY=${BUSY:-3}
NICE=${NICE:-0}
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done; }
trap cleanup EXIT INT TERM
for _ in $(seq "$BUSY"); do
    nice -n "$NICE" python3 -c "while True: pass" &
    pids+=($!)
done
echo "busy loops: ${BUSY} at nice ${NICE} (pids ${pids[*]}); $(nproc) cores"
failed=0
for i in $(seq "$RUNS"); do
    log=$(mktemp -t loaded_suite.XXXXXX)
    t0=$(date +%s)
    python -m pytest -q -p no:cacheprovider "$@" >"$log" 2>&1
    rc=$?
    t1=$(date +%s)
    summary=$(grep -E '^(=+ )?[0-9]+ (passed|failed)' "$log" | tail -1)
    echo "run ${i}/${RUNS}: exit ${rc}, $((t1 - t0)) s wall: ${summary}"
    if [ "$rc" -ne 0 ]; then
        failed=$((failed + 1))
        grep -E '^(FAILED|ERROR) ' "$log" | sed 's/^/    /'
        echo "    full output: ${log}"
    else
        rm -f "$log"
    fi
done
echo "${RUNS} runs, $((RUNS - failed)) green"
[ "$failed" -eq 0 ]
