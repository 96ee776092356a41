#!/usr/bin/env bash
# Instructions per control step of the fixed-point NEAT controller, counted by
# valgrind's callgrind (a figure that machine noise does not move):
#
#   benches/control_step_instructions.sh [OUT.json]
#
# Builds neat-control's `control_step_instructions` bench in the release
# profile (tract-free, seconds), runs each case under callgrind with collection
# on only inside `measured_steps` (its callees included), and divides the
# instructions counted there by the steps it ran. Writes a JSON line per case
# to OUT.json (or stdout): case, steps, instructions, instructions per step,
# the CPU and the valgrind version.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v valgrind >/dev/null || { echo "valgrind is not installed (apt-get install valgrind)" >&2; exit 2; }
out=${1:-/dev/stdout}
bin=$(cargo bench -p neat-control --bench control_step_instructions --no-run --message-format=json 2>/dev/null |
  python3 -c 'import json,sys
for l in sys.stdin:
    m=json.loads(l)
    if m.get("reason")=="compiler-artifact" and m.get("executable") and m["target"]["name"]=="control_step_instructions":
        print(m["executable"])' | tail -1)
[[ -x $bin ]] || { echo "could not build the control_step_instructions bench" >&2; exit 1; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cpu=$(awk -F': ' '/model name/ { print $2; exit }' /proc/cpuinfo)
: >"$work/lines"
for case in varied full-plan; do
  steps=$("$bin" "$case" | awk '{ print $3 }')
  valgrind --tool=callgrind --callgrind-out-file="$work/cg.$case" \
    --collect-atstart=no --toggle-collect='*measured_steps*' "$bin" "$case" >/dev/null 2>"$work/vg.$case"
  ir=$(awk '/^summary:|^totals:/ { print $2; exit }' "$work/cg.$case")
  python3 - "$case" "$steps" "$ir" "$cpu" "$(valgrind --version)" >>"$work/lines" <<'PY'
import json, sys
case, steps, ir, cpu, vg = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5]
print(json.dumps({"case": case, "steps": steps, "instructions": ir,
                  "instructions_per_step": round(ir / steps, 1), "cpu": cpu, "valgrind": vg}))
PY
done
cat "$work/lines" >"$out"
