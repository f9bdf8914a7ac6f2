#!/usr/bin/env bash
# The paper's Experiments 1 and 2 at full length: agents 1, 2 and 3, 20,000 episodes each,
# under the paper's rules (Pong-v5, its defaults), over seeds 0-2, as two sweeps:
#   OUT/exp1/<agent1|agent2>/seed-<S>/   and   OUT/exp2/agent3/seed-<S>/
# (agent 2 is the same in both experiments, so it runs once, in exp1).
#
# Order: seed 0 of every agent first, then agent 1's other seeds, then those of agents 2 and
# 3. Every step is a `sweep --resume`: run the script again after any stop (Ctrl-C, a reboot,
# a kill) and each run goes on from its last checkpoint, exactly as if it had not stopped;
# finished runs are skipped.
#
# Usage: scripts/reproduce-paper.sh [OUT] (default artifacts/paper). The program is
# $PIXEL_PERFECT, else target/release/pixel-perfect (build it with `cargo build --release`).
# Runs at the lowest CPU priority, so the machine stays usable; the metrics do not depend on
# the load, only the wall clock does.
set -euo pipefail

out=${1:-artifacts/paper}
program=${PIXEL_PERFECT:-target/release/pixel-perfect}
[ -x "$program" ] || { echo "no program at $program: run cargo build --release" >&2; exit 1; }
mkdir -p "$out"
# Under Linux's autogroup scheduling a process started in a session of its own (setsid, a
# terminal) is weighed against other sessions whatever its nice value: lower the whole group.
if [ -w /proc/self/autogroup ]; then echo 19 > /proc/self/autogroup 2>/dev/null || true; fi

sweep() { nice -n 19 "$program" sweep "$@" --resume; }

# 1. Seed 0 of agents 1, 2 and 3 (three runs, one thread each).
sweep exp1 --seeds 0 --jobs 2 --out "$out/exp1" &
first=$!
sweep exp2 --agents agent3 --seeds 0 --jobs 1 --out "$out/exp2" &
second=$!
wait "$first"
wait "$second"

# 2. Agent 1's seeds 1 and 2.
sweep exp1 --agents agent1 --seeds 0-2 --jobs 2 --out "$out/exp1"

# 3. Agents 2 and 3's seeds 1 and 2 (the exp1 sweep lists all of its runs again).
sweep exp1 --seeds 0-2 --jobs 1 --out "$out/exp1" &
first=$!
sweep exp2 --agents agent3 --seeds 0-2 --jobs 1 --out "$out/exp2" &
second=$!
wait "$first"
wait "$second"
echo "all runs done: report them with"
echo "  $program report $out   # every agent, with the paper's conclusions checked"
