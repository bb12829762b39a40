#!/usr/bin/env bash
# The test suite (slow tests included unless HAHOI_FAST=1; long ones with HAHOI_LONG=1). Extra arguments go to pytest.
# HAHOI_TEST_WORKERS: parallel pytest-xdist workers (default 0: serial), a test file per worker. On the
# 2-core VM two workers were no faster: 452 passed in 1750 s, with torch fits 5x slower under contention.
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$ROOT"
# headless Chromium (Debian's package) loads the HTML report in tests/review/test_report.py; ffmpeg
# makes the container cases of tests/test_video.py (stream-copy cuts with edit lists)
if ! { command -v chromium && command -v ffmpeg; } >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
  sudo_=""; [[ "$(id -u)" != 0 ]] && command -v sudo >/dev/null 2>&1 && sudo_="sudo -n"
  echo "installing chromium and ffmpeg (apt-get) for the report and container tests" >&2
  { $sudo_ apt-get update -qq && DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq --no-install-recommends chromium ffmpeg; } >&2 \
    || echo "warning: chromium / ffmpeg could not be installed; the tests that need them will fail" >&2
fi
args=(-q -ra --timeout=1200)
# HAHOI_FAST=1: no slow tests; long tests (the bad-input corpus job, kills and faults with resume,
# submit and placement on a loopback cluster, S3 conversion, full tmpfs, prompt-less detection) only
# with HAHOI_LONG=1, which .ci/run sets: about 20 minutes more on 2 cores (default run: 18 minutes)
marks=()
[[ "${HAHOI_FAST:-0}" == 1 ]] && marks+=("not slow")
[[ "${HAHOI_LONG:-0}" != 1 ]] && marks+=("not long")
if [[ ${#marks[@]} -gt 0 ]]; then m="${marks[0]}"; for x in "${marks[@]:1}"; do m="$m and $x"; done; args+=(-m "$m"); fi
workers="${HAHOI_TEST_WORKERS:-0}"
[[ "$workers" -gt 0 ]] && args+=(-n "$workers" --dist loadfile)
# the versions this run resolved (results of the learning and tracking tests depend on them)
python -m pip list 2>/dev/null | grep -iE "^(numpy|torch|warp-lang|newton|mujoco|mujoco-warp|opencv-python-headless|scipy|anny|smplx) " | tr -s ' ' | paste -sd ';' >&2
python -m pytest "${args[@]}" "$@"
