# Sourced by .ci/run and .ci/lowest: the README's commands, read from the README itself so that CI runs
# exactly what a new user is told to run.
readme_block() {  # the first command of the first fenced block under the README heading "$1"
  # a heading is a line starting with #s and a space outside a block, its title "$1" as a whole word (so
  # "test" is not "Testing data"); in the block, blank lines and shell comments are skipped
  awk -v want="$1" '
    !inblk && /^#+ / { t = tolower($0); sub(/^#+ /, "", t)
                       insec = (index(t, tolower(want)) == 1 && substr(t, length(want) + 1, 1) !~ /[a-z0-9]/); next }
    insec && /^```/ { if (inblk) exit; inblk = 1; next }
    insec && inblk && NF && $1 !~ /^#/ { print; exit }' README.md
}
