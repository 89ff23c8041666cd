# shellcheck shell=bash
# stages.sh: timed, resumable stages for the pipeline scripts, sourced after their `cd` to the
# repository root. A finished stage leaves its wall time in $OUT/.done/NAME, so a rerun of the
# same command skips it and goes on from the first unfinished one.
#
#   STAGE_PROG=NAME (the script's name, for its messages); STAGES=() and $OUT set by the caller
#   stage_done NAME START_SECONDS   time the stage into STAGES and mark it finished
#   finished NAME                   true (its earlier time recorded) if an earlier run finished it
#   write_stages_md                 the stages and their times so far → $OUT/stages.md
#                                   (T_ALL=$SECONDS set by the caller at its start)

stage_done() {
    local s=$((SECONDS - $2))
    STAGES+=("$1 $s")
    echo "$s" >"$OUT/.done/$1"
    echo "$STAGE_PROG: stage $1 took ${s} s"
}

finished() {
    [[ -f $OUT/.done/$1 ]] || return 1
    STAGES+=("$1 $(cat "$OUT/.done/$1") (earlier run)")
    echo "$STAGE_PROG: stage $1 finished in an earlier run; skipped"
}

write_stages_md() {
    {
        echo "| stage | wall s |"
        echo "| --- | --- |"
        for st in "${STAGES[@]}"; do echo "| ${st%% *} | ${st#* } |"; done
        echo "| total (this run) | $((SECONDS - T_ALL)) |"
    } >"$OUT/stages.md"
}
