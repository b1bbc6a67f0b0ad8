#!/usr/bin/env bash
# Find a Python >= 3.12 and print the absolute path of its interpreter on stdout.
# Order: python3.13, python3.12, python3 (each only if it actually runs and is new
# enough -- pyenv shims exist under these names but fail unless PYENV_VERSION is
# set, so a failing candidate just means "try the next"); then the newest
# version >= 3.12 that `pyenv versions --bare` lists. Exits 1 with a message if
# none is found. Uses only bash builtins outside the pyenv branch.
set -euo pipefail

MIN_MAJOR=3
MIN_MINOR=12
CHECK="import sys; sys.exit(0 if sys.version_info >= (${MIN_MAJOR},${MIN_MINOR}) else 1)"
WHERE="import sys; print(sys.executable)"

# try CMD...: succeed (printing the real interpreter path) if CMD runs and is >= 3.12.
try() {
    local exe
    "$@" -c "$CHECK" >/dev/null 2>&1 || return 1
    exe="$("$@" -c "$WHERE" 2>/dev/null)" || return 1
    [[ -n "$exe" && -x "$exe" ]] || return 1
    printf '%s\n' "$exe"
}

for p in python3.13 python3.12 python3; do
    if command -v "$p" >/dev/null 2>&1 && try "$p"; then
        exit 0
    fi
done

if command -v pyenv >/dev/null 2>&1; then
    # Qualifying plain versions (e.g. 3.12.1; not 3.13.0t, envs, conda, ...).
    vers=() keys=()
    while IFS= read -r v; do
        v="${v//[[:space:]]/}"
        if [[ "$v" =~ ^([0-9]+)\.([0-9]+)\.([0-9]+)$ ]]; then
            ma=$((10#${BASH_REMATCH[1]})) mi=$((10#${BASH_REMATCH[2]})) pa=$((10#${BASH_REMATCH[3]}))
            if (( ma > MIN_MAJOR || (ma == MIN_MAJOR && mi >= MIN_MINOR) )); then
                vers+=("$v") keys+=($(( ma * 1000000 + mi * 1000 + pa )))
            fi
        fi
    done < <(pyenv versions --bare 2>/dev/null || true)
    root="$(pyenv root 2>/dev/null || true)"
    # Newest first; fall back to older ones if the newest does not run.
    while (( ${#vers[@]} > 0 )); do
        bi=0
        for i in "${!vers[@]}"; do (( keys[i] > keys[bi] )) && bi=$i; done
        v="${vers[bi]}"
        if [[ -n "$root" && -x "$root/versions/$v/bin/python3" ]] && try "$root/versions/$v/bin/python3"; then
            exit 0
        fi
        if try env PYENV_VERSION="$v" "python${v%.*}"; then
            exit 0
        fi
        unset 'vers[bi]' 'keys[bi]'
        vers=("${vers[@]}") keys=("${keys[@]}")
    done
fi

echo "vmenv needs Python >= ${MIN_MAJOR}.${MIN_MINOR}; install it (e.g. pyenv install ${MIN_MAJOR}.${MIN_MINOR}) and re-run" >&2
exit 1
