#!/usr/bin/env bash
# Runs a command with the services Choreo's tests need, and stops them afterwards:
#   - Xvfb (a virtual display, for real glfw windows), DISPLAY exported;
#   - jackd with the dummy backend (a real-time audio clock, no sound card), under its own
#     server name exported as JACK_DEFAULT_SERVER so it never touches a user's JACK server.
set -uo pipefail
tmp=$(mktemp -d)
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done; wait 2>/dev/null; rm -rf "$tmp"; }
trap cleanup EXIT INT TERM

if command -v Xvfb >/dev/null; then
  Xvfb -displayfd 3 -screen 0 1280x720x24 -nolisten tcp 3>"$tmp/display" 2>"$tmp/xvfb.log" &
  pids+=($!)
  for _ in $(seq 100); do [ -s "$tmp/display" ] && break; sleep 0.1; done
  if [ -s "$tmp/display" ]; then export DISPLAY=":$(head -n1 "$tmp/display")"; else echo "warning: Xvfb did not start" >&2; fi
fi

if command -v jackd >/dev/null; then
  export JACK_DEFAULT_SERVER="choreo-test-$$" JACK_NO_START_SERVER=1
  jackd --no-realtime -n "$JACK_DEFAULT_SERVER" -d dummy -r 48000 -p 256 -C 2 -P 2 >"$tmp/jackd.log" 2>&1 &
  pids+=($!)
  jack_wait -w -t 10 >/dev/null 2>&1 || { echo "warning: jackd did not start:" >&2; cat "$tmp/jackd.log" >&2; }
fi

"$@"
