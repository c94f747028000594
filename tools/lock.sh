#!/usr/bin/env bash
# `make lock`: re-resolve every dependency from pyproject.toml's ranges in a brand-new venv,
# run the whole test suite there, and only if it passes write constraints.txt with the exact
# version of every installed package (transitive ones included). `make` installs with
# `pip install -c constraints.txt ...`, so every fresh machine gets the environment that passed.
#   LOCK_SKIP_TESTS=1 make lock   # freeze without running the suite (not recommended)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-python3}
PIP_FLAGS=${PIP_FLAGS:---disable-pip-version-check --progress-bar off}
work="$(mktemp -d "${TMPDIR:-/tmp}/hoflow-lock.XXXXXX")"
trap 'rm -rf "$work"' EXIT
echo "lock: resolving in a fresh venv at $work/venv"
"$PY" -m venv "$work/venv"
# shellcheck disable=SC2086
"$work/venv/bin/pip" install $PIP_FLAGS "torch==2.13.0" -e ".[all,dev]"
if [ "${LOCK_SKIP_TESTS:-0}" != 1 ]; then
    echo "lock: running the test suite against the new resolution"
    "$work/venv/bin/python" -m pytest -q -p no:cacheprovider
fi
{
    echo "# Exact versions of every package the test suite passed with (\`make lock\` writes this;"
    echo "# \`make\` installs with \`pip install -c constraints.txt ...\`). Library users: pyproject.toml"
    echo "# keeps ranges. Python $("$work/venv/bin/python" -c 'import platform; print(platform.python_version())'), $(uname -m), $(date -u +%Y-%m-%d)."
    "$work/venv/bin/pip" freeze --exclude-editable --disable-pip-version-check | LC_ALL=C sort -f
} > constraints.txt.tmp
mv constraints.txt.tmp constraints.txt
echo "lock: wrote constraints.txt ($(grep -vc '^#' constraints.txt) packages)"
