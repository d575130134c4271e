#!/usr/bin/env bash
# The whole test suite on a busy machine, as a developer's laptop is: two CPU-bound busy
# loops at nice 10 beside it (one per core on a 2-core machine), RUNS times in a row.
# Prints one line per run (wall time, pytest's summary) and exits non-zero unless every
# run passed. Extra arguments go to pytest.
#
#     bash benchmarks/loaded_suite.sh            # 3 runs, the README's test command
#     RUNS=1 bash benchmarks/loaded_suite.sh -x tests/sitl
set -uo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-3}
BUSY=${BUSY:-2}
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done; }
trap cleanup EXIT INT TERM
for _ in $(seq "$BUSY"); do
    nice -n 10 python3 -c "while True: pass" &
    pids+=($!)
done
echo "busy loops: ${BUSY} at nice 10 (pids ${pids[*]}); $(nproc) cores"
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
