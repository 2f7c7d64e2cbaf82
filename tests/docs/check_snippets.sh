#!/usr/bin/env bash
# Compiles every ```cpp block of the given Markdown files, so that no documented snippet can rot.
# A block with `int main` is a whole program and is compiled as it is; any other block is the
# body of a function: its #include and `using namespace` lines go to the top of the file, after
# <lvla/lvla.hpp> and `using namespace lvla;` (and <lvla/sim/sim.hpp> when the block names sim), and
# the rest becomes `void snippet() { ... }`. API synopses are fenced as ```text, not ```cpp.
# Usage: check_snippets.sh OUT_DIR "CXX FLAGS..." FILE.md...   (syntax-only compiles)
set -u
out=$1; cxx=$2; shift 2
rm -rf "$out" && mkdir -p "$out" || exit 1
n=0; failed=0
for md in "$@"; do
  base=$(basename "$md" .md)
  # split the file's cpp blocks into $out/<base>_<k>.block
  awk -v dir="$out" -v base="$base" '
    /^```cpp[[:space:]]*$/ { k++; f = sprintf("%s/%s_%d.block", dir, base, k); inblock = 1; next }
    /^```/ { if (inblock) close(f); inblock = 0; next }
    inblock { print > f }' "$md"
done
for b in "$out"/*.block; do
  [ -e "$b" ] || continue
  n=$((n + 1))
  src=${b%.block}.cpp
  if grep -q 'int main' "$b"; then
    cp "$b" "$src"
  else
    {
      echo '#include <lvla/lvla.hpp>'
      echo 'using namespace lvla;'
      grep -q 'sim' "$b" && echo '#include <lvla/sim/sim.hpp>'
      grep -E '^[[:space:]]*(#include|using namespace)' "$b"
      echo '[[maybe_unused]] static void snippet() {'
      grep -vE '^[[:space:]]*(#include|using namespace)' "$b"
      echo '}'
    } > "$src"
  fi
  # shellcheck disable=SC2086
  if $cxx -fsyntax-only "$src" 2> "${src%.cpp}.log"; then
    echo "ok   $(basename "$src")"
  else
    failed=$((failed + 1))
    echo "FAIL $(basename "$src") (from $(basename "$b" .block | sed 's/_[0-9]*$//').md):"
    head -n 30 "${src%.cpp}.log"
  fi
done
echo "$((n - failed)) passed, $failed failed"
[ "$failed" -eq 0 ] && [ "$n" -gt 0 ]
