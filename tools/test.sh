#!/usr/bin/env bash
# The test suite (slow tests included unless HAHOI_FAST=1). Extra arguments go to pytest.
# HAHOI_TEST_WORKERS: parallel pytest-xdist workers (default: the CPU count, at most 2; 0 = serial).
# A test file runs in one worker (its module fixtures are built once); most tests keep one core busy.
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$ROOT"
args=(-q -ra --timeout=1200)
[[ "${HAHOI_FAST:-0}" == 1 ]] && args+=(-m "not slow")
workers="${HAHOI_TEST_WORKERS:-$(( $(nproc) < 2 ? $(nproc) : 2 ))}"
[[ "$workers" -gt 0 ]] && args+=(-n "$workers" --dist loadfile)
python -m pytest "${args[@]}" "$@"
