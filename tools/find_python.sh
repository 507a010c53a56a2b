#!/usr/bin/env bash
# Print the path of a Python >= 3.12 interpreter (the DOLFINx wheel needs it), or fail
# with a message naming what is needed. Order: $PYTHON, python3.13/3.12 on PATH, pyenv.
set -u
ok() { "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; }
cands=()
[ -n "${PYTHON:-}" ] && cands+=("$PYTHON")
for v in python3.12 python3.13 python3; do
  p=$(command -v "$v" 2>/dev/null) && cands+=("$p")
done
root=${PYENV_ROOT:-$HOME/.pyenv}
for p in $(ls -d "$root"/versions/3.1[2-9]*/bin/python3 2>/dev/null | sort -V); do cands+=("$p"); done
for p in /usr/bin/python3.13 /usr/bin/python3.12 /usr/local/bin/python3.13 /usr/local/bin/python3.12; do
  [ -x "$p" ] && cands+=("$p")
done
for p in "${cands[@]}"; do
  # a pyenv shim may exist without its version being active: run it to be sure
  if ok "$p"; then "$p" -c 'import sys; print(sys.executable)'; exit 0; fi
done
echo "rvehom set-up: no Python >= 3.12 found (tried \$PYTHON, python3.13, python3.12, python3 on PATH and $root/versions/3.12+)." >&2
echo "Install Python 3.12 or newer (e.g. 'pyenv install 3.12') or set PYTHON=/path/to/python3.12." >&2
exit 1
