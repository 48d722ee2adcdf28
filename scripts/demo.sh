#!/usr/bin/env bash
# The main job: install what is missing, build Release into build/, then make
# a cartoon character with a short sequence of poses and write everything a
# person looks at into out/demo/ (see README).
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
lpuppet_install_missing
lpuppet_build "$LPUPPET_ROOT/build" -DLPUPPET_BUILD_TESTS=OFF -DLPUPPET_BUILD_EXAMPLES=ON
"$LPUPPET_ROOT/build/lpuppet" demo --out "$LPUPPET_ROOT/out/demo" "$@"
