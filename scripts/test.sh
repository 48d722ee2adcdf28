#!/usr/bin/env bash
# The test command: install what is missing, build Release (tests and
# examples) into build/, and run the test suite with ctest.
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
lpuppet_install_missing
lpuppet_build "$LPUPPET_ROOT/build" -DLPUPPET_BUILD_TESTS=ON -DLPUPPET_BUILD_EXAMPLES=ON
cd "$LPUPPET_ROOT/build"
ctest --output-on-failure -j "$LPUPPET_JOBS" "$@"
