#!/usr/bin/env bash
# Packaging check, run by .ci/run after `make test`: what a user gets from `pip install .`
# alone. Builds a fresh virtual environment with only the base install of this source tree
# (not editable, no extras), then runs .ci/check_base_install.py in it: every module imports,
# every console script and sub-command answers --help, the documented commands run on a small
# input. Reuses pip's cache. KEEP=1 keeps the environment and the outputs (path printed).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d "${TMPDIR:-/tmp}/kestrel-base-install.XXXXXX")"
if [ "${KEEP:-0}" = 1 ]; then
    echo "check_base_install: keeping $work"
else
    trap 'rm -rf "$work"' EXIT
fi

# Only the files a clone would have (tracked, plus new files that are not ignored), so a local
# build/ directory or .venv never reaches the wheel.
mkdir "$work/src"
(
    cd "$repo"
    git ls-files -z --cached --others --exclude-standard |
        while IFS= read -r -d '' f; do if [ -e "$f" ]; then printf '%s\0' "$f"; fi; done |
        tar --null -T - -cf -
) | tar -C "$work/src" -xf -

start=$(date +%s)
"${PYTHON:-python3}" -m venv "$work/venv"
# --no-compile: byte-compiling the 1.3 GB of dependencies would double the install time; the
# imports below compile what they load.
"$work/venv/bin/python" -m pip install -qq --no-compile "$work/src"
"$work/venv/bin/python" -m pip check
echo "check_base_install: base install in $(( $(date +%s) - start )) s"

# Run from outside the source tree: modules must come from the installed wheel.
cd "$work"
"$work/venv/bin/python" "$repo/.ci/check_base_install.py" --src "$work/src" --work "$work/run"
