# Paper Table 1 (section 5.1): zero-shot evaluation of agents trained on Empty and DoorKey, on Empty,
# Empty-Random and Unlock, against the upper bound: a PPO-KGRL agent trained on the test env itself.
# Budgets: the presets' (Empty-5x5 50k, Empty-Random-5x5 100k, DoorKey-5x5 300k, Unlock 500k,
# DoorKey-8x8 1M frames); 100 evaluation episodes per cell and seed, sampled actions as the presets say.
# "Empty" is Empty-5x5 and "Empty-Random" Empty-Random-5x5 (the paper names no size; 5x5 is the size of
# its other Empty runs in Figure 3 and matches DoorKey-5x5).
title: "Table 1: zero-shot evaluation (average and minimum return)"
seeds: 5
metric: return
notes: >-
  Each entry is the mean return over all evaluation episodes of all seeds (100 episodes a seed), and in
  brackets two minima: the lowest episode return among them, then the lowest seed's mean return. The paper
  reports "the average and minimal returns" of its 5 agents; it does not say whether the minimum is over
  episodes or over agents' means.
cells:
  - {id: empty-ppo, env: MiniGrid-Empty-5x5-v0, method: rl,
     evals: [{key: empty-random, env: MiniGrid-Empty-Random-5x5-v0}]}
  - {id: empty-kgrl, env: MiniGrid-Empty-5x5-v0, method: kgrl, knowledge: [go_to_goal],
     evals: [{key: empty-random, env: MiniGrid-Empty-Random-5x5-v0}]}
  - id: dk5-ppo
    env: MiniGrid-DoorKey-5x5-v0
    method: rl
    evals:
      - {key: empty, env: MiniGrid-Empty-5x5-v0}
      - {key: empty-random, env: MiniGrid-Empty-Random-5x5-v0}
      - {key: unlock, env: MiniGrid-Unlock-v0}
  - id: dk5-kgrl
    env: MiniGrid-DoorKey-5x5-v0
    method: kgrl
    knowledge: [get_key, open_door, go_to_goal]
    evals:
      - {key: empty, env: MiniGrid-Empty-5x5-v0}
      - {key: empty-random, env: MiniGrid-Empty-Random-5x5-v0}
      - {key: unlock, env: MiniGrid-Unlock-v0}
  - {id: dk8-ppo, env: MiniGrid-DoorKey-8x8-v0, method: rl, evals: [{key: unlock, env: MiniGrid-Unlock-v0}]}
  - {id: dk8-kgrl, env: MiniGrid-DoorKey-8x8-v0, method: kgrl, knowledge: [get_key, open_door, go_to_goal],
     evals: [{key: unlock, env: MiniGrid-Unlock-v0}]}
  - {id: upper-empty-random, label: PPO-KGRL (upper bound), env: MiniGrid-Empty-Random-5x5-v0, method: kgrl,
     knowledge: [go_to_goal]}
  - {id: upper-unlock, label: PPO-KGRL (upper bound), env: MiniGrid-Unlock-v0, method: kgrl,
     knowledge: [get_key, open_door]}
report:
  tables:
    - title: "Table 1: zero-shot evaluation, mean return (lowest episode / lowest agent)"
      value: return
      columns:
        - Empty → Empty-Random
        - DoorKey-5x5 → Empty
        - DoorKey-5x5 → Empty-Random
        - DoorKey-5x5 → Unlock
        - DoorKey-8x8 → Unlock
      rows:
        - name: PPO
          cells: [empty-ppo:empty-random, dk5-ppo:empty, dk5-ppo:empty-random, dk5-ppo:unlock, dk8-ppo:unlock]
          paper: ["0.92 (0.71)", "0.55 (0.05)", "0.79 (0.03)", "0.43 (0)", "0 (0)"]
        - name: PPO-KGRL
          cells: [empty-kgrl:empty-random, dk5-kgrl:empty, dk5-kgrl:empty-random, dk5-kgrl:unlock, dk8-kgrl:unlock]
          paper: ["0.94 (0.77)", "0.88 (0.55)", "0.90 (0.55)", "0.54 (0)", "0.85 (0)"]
        - name: Upper bound (PPO-KGRL trained on the test env)
          cells: [upper-empty-random:final, empty-kgrl:final, upper-empty-random:final, upper-unlock:final,
                  upper-unlock:final]
          paper: ["0.95 (0.84)", "0.93 (0.87)", "0.95 (0.84)", "0.94 (0.84)", "0.94 (0.84)"]
