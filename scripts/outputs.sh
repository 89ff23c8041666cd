# shellcheck shell=bash
# outputs.sh: output checks for the scripts, sourced after their `cd` to the repository root
# (docs/design.md § Hardening): every output folder is proved to take files before any work,
# and a bad one is one line and exit 2, as the console scripts do it.
#
#   need_dir PROG WHAT DIR          DIR is a folder that takes files (made now if missing)
#   need_dir_beside PROG WHAT DIR   DIR (built beside itself, then renamed into place) is no
#                                   file, and its parent folder takes files

_dir_problem() {  # _dir_problem DIR: why DIR cannot take files (nothing: it can; made now)
    local dir=$1 probe
    if [[ -e $dir && ! -d $dir ]]; then
        echo "$dir is a file, not a folder"
    elif ! mkdir -p -- "$dir" 2>/dev/null; then
        echo "$dir cannot be made (a file in its path, or no permission)"
    elif ! probe=$(mktemp -p "$dir" .write-probe-XXXXXX 2>/dev/null); then
        echo "$dir is not writable"
    else
        rm -f -- "$probe"
    fi
}

need_dir() {
    local problem
    problem=$(_dir_problem "$3")
    if [[ -n $problem ]]; then
        echo "$1: $2: $problem; choose another $2" >&2
        exit 2
    fi
}

need_dir_beside() {
    local problem
    if [[ -e $3 && ! -d $3 ]]; then
        echo "$1: $2: $3 is a file, not a folder; choose another $2" >&2
        exit 2
    fi
    problem=$(_dir_problem "$(dirname -- "$3")")
    if [[ -n $problem ]]; then
        echo "$1: $2 $3 cannot be written: $problem; choose another $2" >&2
        exit 2
    fi
}
