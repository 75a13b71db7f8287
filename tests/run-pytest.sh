#!/usr/bin/env bash
# Runs the whole suite, every marker included. pytest's exit 5 (nothing collected) is a failure too.
#
# Test modules run side by side in TEELAB_TEST_WORKERS processes (default: the CPU count, at
# most 4): nearly every test trains or serves on one thread, so on 2 cores two workers take
# the suite from 24 minutes to 16-18 (pytest, 2-vCPU VM). A module's tests stay in one worker (loadscope),
# so its module fixtures (a trained model, a server) are built once. 1: no workers.
# --no-loadscope-reorder keeps tests/conftest.py's order (longest modules first): xdist would
# otherwise queue modules by test count, which put the one-test, minutes-long modules last
# and left one worker running them alone for the last 4 minutes (CI-style run, 2026-12-23).
set -u
python="${1:-python}"
cores=$(nproc 2>/dev/null || echo 1)
workers="${TEELAB_TEST_WORKERS:-$(( cores < 4 ? cores : 4 ))}"
parallel=()
if [ "$workers" -gt 1 ]; then parallel=(-n "$workers" --dist loadscope --no-loadscope-reorder); fi
"$python" -m pytest tests "${parallel[@]}" "${@:2}"
rc=$?
if [ "$rc" -eq 5 ]; then echo "pytest collected no tests" >&2; exit 1; fi
exit "$rc"
