# Runs named check functions in order, printing one line per check; stops at the first failure
# and names it. Sourced by the check scripts of this folder.
run_checks() {
  local work=$1; shift
  rm -rf "$work" && mkdir -p "$work" || { echo "cannot create the work folder $work"; return 1; }
  local n=0 start
  for c in "$@"; do
    if ! declare -F "$c" > /dev/null; then echo "unknown check '$c'"; exit 2; fi
    start=$SECONDS
    if "$c" > "$work/check_$c.log" 2>&1; then
      n=$((n + 1)); echo "ok   $c ($((SECONDS - start)) s)"
    else
      echo "FAIL $c: its output follows (also in $work/check_$c.log)"; tail -n 40 "$work/check_$c.log"
      echo "$n passed, 1 failed"
      exit 1
    fi
  done
  echo "$n passed, 0 failed"
}
