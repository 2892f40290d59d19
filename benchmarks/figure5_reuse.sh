#!/usr/bin/env bash
# Paper Figure 5 on DoorKey-8x8: reuse of agents trained on other tasks, against PPO and PPO-KGRL(all).
# Run from the repository root with the project's venv active (or KGRL=.venv/bin):
#   bash benchmarks/figure5_reuse.sh [OUT_DIR] [SEEDS] [MAX_FRAMES]
# 1. trains the agents to reuse with `kgrl train` (Unlock with get_key+open_door, Empty-Random-5x5 with
#    go_to_goal, the presets' frames) and exports them with `kgrl knowledge export`;
# 2. runs `python -m benchmarks sample-efficiency` on DoorKey-8x8 for PPO-KGRL(all), PPO,
#    Unlock (reused) + go_to_goal and Unlock (reused) + Empty-Random (reused), two processes at a time.
set -euo pipefail
OUT=${1:-bench-results/figure5}
SEEDS=${2:-3}
MAX=${3:-1000000}
BIN=${KGRL:-.venv/bin}
ENV=MiniGrid-DoorKey-8x8-v0
SE=("$BIN/python" -m benchmarks --results-dir "$OUT" sample-efficiency --envs "$ENV" --seeds "$SEEDS"
    --max-frames "$MAX" --eval-every 50000 --eval-episodes 30 --confirm-episodes 100)
mkdir -p "$OUT"
"$BIN/kgrl" train --env MiniGrid-Unlock-v0 --out "$OUT/unlock" --no-progress --overwrite > "$OUT/unlock.log" 2>&1
"$BIN/kgrl" knowledge export "$OUT/unlock" --name unlock --out "$OUT/unlock.kgrl"
"$BIN/kgrl" train --env MiniGrid-Empty-Random-5x5-v0 --out "$OUT/empty_random" --no-progress --overwrite \
    > "$OUT/empty_random.log" 2>&1
"$BIN/kgrl" knowledge export "$OUT/empty_random" --name empty_random --out "$OUT/empty_random.kgrl"
(
    "${SE[@]}" --methods kgrl --knowledge "$OUT/unlock.kgrl" go_to_goal --log "$OUT/reuse_goal.jsonl"
    "${SE[@]}" --methods kgrl --knowledge "$OUT/unlock.kgrl" "$OUT/empty_random.kgrl" --log "$OUT/reuse_reuse.jsonl"
) > "$OUT/reuse.log" 2>&1 &
(
    "${SE[@]}" --methods kgrl --log "$OUT/kgrl_all.jsonl"
    "${SE[@]}" --methods rl --log "$OUT/ppo.jsonl"
) > "$OUT/baselines.log" 2>&1 &
wait
echo "done: $OUT"
