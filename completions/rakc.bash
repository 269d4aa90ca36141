# bash completion for rakc (the rakcd command line).
# Install: sudo install -m 0644 completions/rakc.bash /usr/share/bash-completion/completions/rakc
#      or: source completions/rakc.bash   (in ~/.bashrc)
# Job and run ids are completed from the running daemon (rakc list -q / rakc runs -q).

_rakc_daemon_opts() {
    # Pass the daemon selection typed so far on to the id queries.
    local i out=()
    for ((i = 1; i < COMP_CWORD; i++)); do
        case "${COMP_WORDS[i]}" in
            --socket|-i|--instance) out+=("${COMP_WORDS[i]}" "${COMP_WORDS[i+1]}") ;;
        esac
    done
    printf '%s\n' "${out[@]}"
}

_rakc() {
    local cur prev words cword
    if declare -F _init_completion >/dev/null 2>&1; then
        _init_completion || return
    else
        cur="${COMP_WORDS[COMP_CWORD]}"; prev="${COMP_WORDS[COMP_CWORD-1]}"
        words=("${COMP_WORDS[@]}"); cword=$COMP_CWORD
    fi

    local commands="upload list jobs start stop estop hold resume reset speed movej metrics status watch runs telemetry report sim demo jog teach sweep replay schema"
    local common="--socket --instance -i --timeout --no-color --help -h"

    case "$prev" in
        --socket) COMPREPLY=($(compgen -f -- "$cur")); return ;;
        -i|--instance)
            COMPREPLY=($(compgen -W "$(ls /run/rakcd 2>/dev/null | grep -v '\.sock$')" -- "$cur")); return ;;
        --timeout|--interval|--duration|-d|--name) return ;;
        --format) COMPREPLY=($(compgen -W "yaml csv" -- "$cur")); return ;;
        --out|-o|--keep) COMPREPLY=($(compgen -d -- "$cur")); return ;;
        --csv|--mcap|--rosbag|--job) COMPREPLY=($(compgen -f -- "$cur")); return ;;
    esac

    # The sub-command is the first word that is not an option or an option's value.
    local i cmd=""
    for ((i = 1; i < cword; i++)); do
        case "${words[i]}" in
            --socket|-i|--instance|--timeout) ((i++)) ;;
            -*) ;;
            *) cmd="${words[i]}"; break ;;
        esac
    done

    if [[ -z "$cmd" ]]; then
        COMPREPLY=($(compgen -W "$commands $common --version" -- "$cur"))
        return
    fi

    local opts
    case "$cmd" in
        upload)    opts="--name --format --start --follow -f --interval --json" ;;
        list|runs) opts="--json -q --quiet" ;;
        start)     opts="--approach --follow -f --interval --json" ;;
        speed)     opts="--json" ;;
        stop|estop|hold|resume|reset|status) opts="--json" ;;
        movej)     opts="--duration -d --follow -f --interval --json" ;;
        watch)     opts="--until-done --interval --json" ;;
        telemetry) opts="--csv --mcap --rosbag --job --json" ;;
        jobs)      opts="--json" ;;
        report)    opts="--out -o" ;;
        replay)    opts="--state-dir --json" ;;
        schema)    opts="--out --requests" ;;
        demo)      opts="--job --keep --json" ;;
        jog)       opts="--tool --frame --speed-deg-s --speed-mm-s --latch --repeat-delay --hold" ;;
        teach)     COMPREPLY=($(compgen -f -- "$cur" 2>/dev/null)); [[ "$cur" == -* ]] || return
                   opts="--force --move-speed-deg-s --min-leg-s --form --blend-mm --move-speed-mm-s --move-accel-mm-s2 --move-angular-speed-deg-s --tool --frame --speed-deg-s --speed-mm-s --latch --repeat-delay --hold" ;;
        sim)       COMPREPLY=($(compgen -f -- "$cur")); return ;;
        sweep)     COMPREPLY=($(compgen -f -- "$cur" 2>/dev/null)); [[ "$cur" == -* ]] || return
                   opts="--grid --mc --samples --seed --robot --workers --dask --out --json" ;;
        *)         opts="" ;;
    esac

    if [[ "$cur" == -* ]]; then
        COMPREPLY=($(compgen -W "$opts $common" -- "$cur"))
        return
    fi
    local sel
    mapfile -t sel < <(_rakc_daemon_opts)
    case "$cmd" in
        upload)
            COMPREPLY=($(compgen -f -X '!*.@(yaml|yml|csv)' -- "$cur") $(compgen -d -- "$cur")) ;;
        start)
            COMPREPLY=($(compgen -W "$(rakc "${sel[@]}" --timeout 2 list -q 2>/dev/null)" -- "$cur")) ;;
        jobs)
            if [[ "$prev" == jobs ]]; then COMPREPLY=($(compgen -W "rm delete" -- "$cur"))
            else COMPREPLY=($(compgen -W "$(rakc "${sel[@]}" --timeout 2 list -q 2>/dev/null)" -- "$cur")); fi ;;
        telemetry|report)
            COMPREPLY=($(compgen -W "$(rakc "${sel[@]}" --timeout 2 runs -q 2>/dev/null)" -- "$cur")) ;;
    esac
}

shopt -s extglob 2>/dev/null
complete -F _rakc rakc
