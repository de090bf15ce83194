#!/usr/bin/env bash
# The end-to-end benchmark: `rrv compute` at default options on the scenes
# whose price the project watches (room3 and room2 of the 2007 program at
# divide 1, the Cornell box at the README's cut, scenes/lounge.xml), with
# the wall time, the peak memory (/usr/bin/time's maximum resident set) and
# the estimated per-patch error (`--estimate-error`, the error estimate's
# own time left out of nothing: it is reported apart by rrv). Every change
# to the default path runs it with the old and the new binary in one run:
#
#     benches/end_to_end.sh --old /tmp/rrv-old --new target/release/rrv
#
# The binaries take turns scene by scene (old, new, old, new with
# --repeat 2), so that a machine whose load changes treats both alike.
# Options:
#   --old BIN / --new BIN   the binaries (--new defaults to target/release/rrv;
#                           without --old only the new one runs)
#   --estimate N            rows sampled for --estimate-error (default 100;
#                           0 leaves the estimate out)
#   --repeat K              runs per binary and scene (default 1)
#   --scenes "a b"          a subset of: room3 room2 cornell lounge
#   --shared DIR            where the 2007 program's scenes are
#                           (default ../shared/scenes/rrv beside the checkout)
#   --timeout S             a run longer than S seconds is stopped and
#                           reported as such (default 1800; lounge took
#                           hours before the near field had a budget)
# Prints one row per run: scene, binary, wall seconds, peak MiB, the time
# line of rrv's summary and the error estimate.
set -euo pipefail
cd "$(dirname "$0")/.."

old=""
new="target/release/rrv"
estimate=100
repeat=1
scenes="room3 room2 cornell lounge"
shared="../shared/scenes/rrv"
limit=1800
while [ $# -gt 0 ]; do
    case "$1" in
        --old) old="$2"; shift 2 ;;
        --new) new="$2"; shift 2 ;;
        --estimate) estimate="$2"; shift 2 ;;
        --repeat) repeat="$2"; shift 2 ;;
        --scenes) scenes="$2"; shift 2 ;;
        --shared) shared="$2"; shift 2 ;;
        --timeout) limit="$2"; shift 2 ;;
        *) echo "end_to_end.sh: unknown option $1" >&2; exit 2 ;;
    esac
done
for bin in $old $new; do
    if [ ! -x "$bin" ]; then
        echo "end_to_end.sh: no binary $bin (cargo build --release first)" >&2
        exit 2
    fi
done
if [ ! -x /usr/bin/time ]; then
    echo "end_to_end.sh: needs /usr/bin/time (apt-get install time)" >&2
    exit 2
fi

scene_args() {
    case "$1" in
        room3) echo "$shared/room3.xml --divide 1" ;;
        room2) echo "$shared/room2.xml --divide 1" ;;
        cornell) echo "scenes/cornell-box.xml" ;;
        lounge) echo "scenes/lounge.xml" ;;
        *) echo "end_to_end.sh: unknown scene $1" >&2; exit 2 ;;
    esac
}

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
printf '%-8s %-5s %9s %9s  %s\n' scene bin "wall s" "peak MiB" "rrv's time line | error estimate"
for scene in $scenes; do
    args=$(scene_args "$scene")
    for _ in $(seq "$repeat"); do
        for label in old new; do
            bin=$old
            [ "$label" = new ] && bin=$new
            [ -z "$bin" ] && continue
            extra=()
            [ "$estimate" -gt 0 ] && extra=(--estimate-error "$estimate")
            # shellcheck disable=SC2086
            status=0
            timeout "$limit" /usr/bin/time -f '%e %M' -o "$work/time" "$bin" compute $args \
                -o "$work/out.xml" "${extra[@]}" >"$work/log" 2>&1 || status=$?
            if [ "$status" -eq 124 ]; then
                printf '%-8s %-5s %9s\n' "$scene" "$label" ">${limit}"
                continue
            elif [ "$status" -ne 0 ]; then
                echo "$scene $label: rrv failed (exit $status):" >&2
                tail -n 5 "$work/log" >&2
                continue
            fi
            read -r wall kib <"$work/time"
            timeline=$(grep -E '^time ' "$work/log" | sed 's/^time *//' || true)
            err=$(grep -E '^error est\.' "$work/log" | sed 's/^error est\. *//' | cut -c1-60 || true)
            printf '%-8s %-5s %9s %9d  %s | %s\n' "$scene" "$label" "$wall" $((kib / 1024)) \
                "$timeline" "$err"
        done
    done
done
