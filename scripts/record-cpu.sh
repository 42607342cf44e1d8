#!/usr/bin/env bash
# What recording and the live view cost navd: navd serve (release) on the
# lab with ten simbots at 100 Hz, each sent back and forth three times, and
# navd's CPU (utime + stime from /proc) over 20 s while they move. Modes run
# interleaved, RUNS times each; prints every run and the medians.
#
#   ./scripts/record-cpu.sh            # plain, --record, --foxglove (no viewer), 5 runs each
#   RUNS=3 PORT=33000 ./scripts/record-cpu.sh
#
# About two minutes a run, on loopback ports PORT and PORT+500. A benchmark,
# not a test: CI does not run it.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/gracenav-target}"
cargo build --quiet --release --workspace --bins
bin="$CARGO_TARGET_DIR/release"
runs="${RUNS:-5}"
port="${PORT:-33000}"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT

# Starts clear of the lab's box and disc; each robot goes to the point
# mirrored through the room's centre and back.
starts=("0.5,0.5" "0.5,1.0" "0.5,3.0" "1.0,0.5" "1.5,0.5" "2.0,3.0" "3.0,3.0" "3.0,0.5" "2.0,0.5" "1.0,3.0")

run() {
    local mode=$1 prefix="cpu-$1-$$-$RANDOM" extra=()
    case $mode in
        record) extra=(--record "$out/$prefix.mcap") ;;
        foxglove) extra=(--foxglove "127.0.0.1:$((port + 500))") ;;
    esac
    RUST_LOG=warn "$bin/navd" serve --map maps/lab.yaml --prefix "$prefix" \
        --listen "tcp/127.0.0.1:$port" "${extra[@]}" 2>"$out/$prefix.log" &
    local navd=$! pids=()
    sleep 4
    for i in "${!starts[@]}"; do
        RUST_LOG=warn "$bin/simbot" --robot "r$i" --start "${starts[$i]}" --prefix "$prefix" \
            --connect "tcp/127.0.0.1:$port" >/dev/null 2>&1 &
        pids+=($!)
    done
    sleep 3
    for i in "${!starts[@]}"; do
        IFS=, read -r x y <<<"${starts[$i]}"
        local mx my
        mx=$(python3 -c "print(3.5 - $x)")
        my=$(python3 -c "print(3.5 - $y)")
        for _ in 1 2 3; do
            for goal in "$mx $my" "$x $y"; do
                # A goal navd refuses is left out alike in every mode.
                "$bin/navctl" --prefix "$prefix" --connect "tcp/127.0.0.1:$port" \
                    goal --robot "r$i" $goal >/dev/null 2>&1 || true
            done
        done
    done
    sleep 2
    local t0 s0 t1 s1
    t0=$(awk '{print $14 + $15}' "/proc/$navd/stat")
    s0=$(date +%s.%N)
    sleep 20
    t1=$(awk '{print $14 + $15}' "/proc/$navd/stat")
    s1=$(date +%s.%N)
    kill "${pids[@]}" 2>/dev/null || true
    sleep 0.5
    kill -TERM "$navd"
    wait "$navd" || true
    python3 -c "print('$mode %.4f' % (($t1 - $t0) / $(getconf CLK_TCK) / ($s1 - $s0)))" | tee -a "$out/cores"
    if [ -f "$out/$prefix.mcap" ]; then
        echo "  recording: $(stat -c %s "$out/$prefix.mcap") bytes"
    fi
}

for _ in $(seq "$runs"); do
    for mode in plain record foxglove; do
        run "$mode"
    done
done
python3 - "$out/cores" <<'EOF'
import statistics, sys
runs = {}
for line in open(sys.argv[1]):
    mode, cores = line.split()
    runs.setdefault(mode, []).append(float(cores))
plain = statistics.median(runs["plain"])
for mode, cores in runs.items():
    m = statistics.median(cores)
    print(f"{mode:9} median {m:.4f} cores over {len(cores)} runs ({(m / plain - 1) * 100:+.1f} % beside plain)")
EOF
