#!/usr/bin/env sh
# Makes recordings/sample.mcap: the demo twin (`laser record --demo`: two
# steps, a gain change, a step back) with an emulated gimbal that follows
# its aim point and sends its telemetry over UDP to `laser bridge`, which
# puts it on the bus with its status and residuals. Everything talks over
# TCP loopback, nothing leaves the machine.
#
#   recordings/make-sample.sh [LASER]   (default: target/release/laser)
set -eu
cd "$(dirname "$0")/.."
LASER=${1:-target/release/laser}
PORT=${PORT:-17447}
UDP=127.0.0.1:${UDP_PORT:-19870}
BUS="--no-multicast-scouting -e tcp/127.0.0.1:$PORT"
OUT=recordings/sample.mcap

rm -f "$OUT"
# The bridge listens; the others connect to it (and find each other).
"$LASER" bridge --udp-json "$UDP" --no-multicast-scouting -l "tcp/127.0.0.1:$PORT" &
BRIDGE=$!
sleep 0.5
# The emulator waits at the centre for the twin, then follows its aim point.
"$LASER" bridge --emulate --wait-s 5 --to "udp-json:$UDP" --duration 13 $BUS -l tcp/127.0.0.1:0 &
EMU=$!
sleep 0.3
"$LASER" record --demo -o "$OUT" $BUS -l tcp/127.0.0.1:0
kill $EMU $BRIDGE 2>/dev/null || true
wait $EMU $BRIDGE 2>/dev/null || true
"$LASER" info "$OUT"
