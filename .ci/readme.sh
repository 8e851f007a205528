# Sourced by .ci/run and .ci/lowest: the README's commands, read from the README itself so that CI runs
# exactly what a new user is told to run.
readme_block() {  # the first command of the first fenced block under the README heading "$1"
  awk -v want="$1" '
    /^#+ / { insec = (tolower($0) ~ "^#+ " tolower(want)); next }
    insec && /^```/ { if (inblk) exit; inblk = 1; next }
    insec && inblk && NF { print; exit }' README.md
}
