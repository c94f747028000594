#!/usr/bin/env bash
# `make fresh-test`: what CI and a newcomer do. Clone the COMMITTED tree (uncommitted changes
# are not included: commit first) into a temporary folder and run `.ci/run` (= `make test`)
# there with a brand-new .venv. KEEP=1 keeps the clone for inspection.
set -uo pipefail
cd "$(dirname "$0")/.."
work="$(mktemp -d "${TMPDIR:-/tmp}/hoflow-fresh.XXXXXX")"
[ "${KEEP:-0}" = 1 ] || trap 'rm -rf "$work"' EXIT
if [ -n "$(git status --porcelain --untracked-files=no)" ]; then
    echo "fresh-test: note: uncommitted changes are NOT part of this test (it clones HEAD)"
fi
echo "fresh-test: cloning $(git rev-parse --short HEAD) into $work/hoflow"
git clone -q --no-hardlinks . "$work/hoflow" || exit 1
# the real-data tests look for ../shared/data next to the checkout, as in this workspace
[ -d ../shared ] && ln -s "$(cd ../shared && pwd)" "$work/shared"
start=$(date +%s)
( cd "$work/hoflow" && ./.ci/run )
rc=$?
echo "fresh-test: exit $rc after $(( $(date +%s) - start )) s (set-up + tests)"
exit $rc
