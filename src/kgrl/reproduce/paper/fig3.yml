# Paper Figure 3 (section 5.1): learning curves of BC, PPO, PPO-BC and PPO-KGRL with the figure's
# knowledge combinations, on six MiniGrid envs. KG1 get_key, KG2 open_door, KG3 go_to_goal.
# The combinations are those the paper's text names (the figure's legends are not in its text): on the
# Empty envs and Unlock, the knowledge each needs and the redundant set KG1+KG2+KG3 ("adding redundant
# knowledge will not affect the performance", Figure 3(a-d)); KG1 against KG2 on Unlock, KG3 against
# KG1+KG2 on DoorKey-8x8. BC and PPO-BC use the knowledge each env needs.
# Budgets: the presets' (Empty-5x5 50k, Empty-Random-5x5 100k, Empty-16x16 1M, Unlock 500k,
# DoorKey-5x5 300k, DoorKey-8x8 1M frames; the paper plots up to 3M for DoorKey-8x8's PPO).
# Each run is evaluated 20 times during training, 10 sampled-action episodes each.
title: "Figure 3: learning curves on MiniGrid"
seeds: 5
eval_points: 20
eval_curve_episodes: 10
metric: return
threshold: 0.9
cells:
  # Empty-5x5
  - {id: empty-5x5-bc, env: MiniGrid-Empty-5x5-v0, method: bc, knowledge: [go_to_goal]}
  - {id: empty-5x5-ppo, env: MiniGrid-Empty-5x5-v0, method: rl}
  - {id: empty-5x5-ppo-bc, env: MiniGrid-Empty-5x5-v0, method: rl+bc, knowledge: [go_to_goal]}
  - {id: empty-5x5-kgrl-kg3, label: PPO-KGRL (KG3), env: MiniGrid-Empty-5x5-v0, method: kgrl, knowledge: [go_to_goal]}
  - {id: empty-5x5-kgrl-kg1kg2kg3, label: PPO-KGRL (KG1+KG2+KG3), env: MiniGrid-Empty-5x5-v0, method: kgrl, knowledge: [get_key, open_door, go_to_goal]}
  # Empty-Random-5x5
  - {id: empty-random-5x5-bc, env: MiniGrid-Empty-Random-5x5-v0, method: bc, knowledge: [go_to_goal]}
  - {id: empty-random-5x5-ppo, env: MiniGrid-Empty-Random-5x5-v0, method: rl}
  - {id: empty-random-5x5-ppo-bc, env: MiniGrid-Empty-Random-5x5-v0, method: rl+bc, knowledge: [go_to_goal]}
  - {id: empty-random-5x5-kgrl-kg3, label: PPO-KGRL (KG3), env: MiniGrid-Empty-Random-5x5-v0, method: kgrl, knowledge: [go_to_goal]}
  - {id: empty-random-5x5-kgrl-kg1kg2kg3, label: PPO-KGRL (KG1+KG2+KG3), env: MiniGrid-Empty-Random-5x5-v0, method: kgrl, knowledge: [get_key, open_door, go_to_goal]}
  # Empty-16x16
  - {id: empty-16x16-bc, env: MiniGrid-Empty-16x16-v0, method: bc, knowledge: [go_to_goal]}
  - {id: empty-16x16-ppo, env: MiniGrid-Empty-16x16-v0, method: rl}
  - {id: empty-16x16-ppo-bc, env: MiniGrid-Empty-16x16-v0, method: rl+bc, knowledge: [go_to_goal]}
  - {id: empty-16x16-kgrl-kg3, label: PPO-KGRL (KG3), env: MiniGrid-Empty-16x16-v0, method: kgrl, knowledge: [go_to_goal]}
  - {id: empty-16x16-kgrl-kg1kg2kg3, label: PPO-KGRL (KG1+KG2+KG3), env: MiniGrid-Empty-16x16-v0, method: kgrl, knowledge: [get_key, open_door, go_to_goal]}
  # Unlock
  - {id: unlock-bc, env: MiniGrid-Unlock-v0, method: bc, knowledge: [get_key, open_door]}
  - {id: unlock-ppo, env: MiniGrid-Unlock-v0, method: rl}
  - {id: unlock-ppo-bc, env: MiniGrid-Unlock-v0, method: rl+bc, knowledge: [get_key, open_door]}
  - {id: unlock-kgrl-kg1, label: PPO-KGRL (KG1), env: MiniGrid-Unlock-v0, method: kgrl, knowledge: [get_key]}
  - {id: unlock-kgrl-kg2, label: PPO-KGRL (KG2), env: MiniGrid-Unlock-v0, method: kgrl, knowledge: [open_door]}
  - {id: unlock-kgrl-kg1kg2, label: PPO-KGRL (KG1+KG2), env: MiniGrid-Unlock-v0, method: kgrl, knowledge: [get_key, open_door]}
  - {id: unlock-kgrl-kg1kg2kg3, label: PPO-KGRL (KG1+KG2+KG3), env: MiniGrid-Unlock-v0, method: kgrl, knowledge: [get_key, open_door, go_to_goal]}
  # DoorKey-5x5
  - {id: doorkey-5x5-bc, env: MiniGrid-DoorKey-5x5-v0, method: bc, knowledge: [get_key, open_door, go_to_goal]}
  - {id: doorkey-5x5-ppo, env: MiniGrid-DoorKey-5x5-v0, method: rl}
  - {id: doorkey-5x5-ppo-bc, env: MiniGrid-DoorKey-5x5-v0, method: rl+bc, knowledge: [get_key, open_door, go_to_goal]}
  - {id: doorkey-5x5-kgrl-kg1kg2kg3, label: PPO-KGRL (KG1+KG2+KG3), env: MiniGrid-DoorKey-5x5-v0, method: kgrl, knowledge: [get_key, open_door, go_to_goal]}
  # DoorKey-8x8
  - {id: doorkey-8x8-bc, env: MiniGrid-DoorKey-8x8-v0, method: bc, knowledge: [get_key, open_door, go_to_goal]}
  - {id: doorkey-8x8-ppo, env: MiniGrid-DoorKey-8x8-v0, method: rl}
  - {id: doorkey-8x8-ppo-bc, env: MiniGrid-DoorKey-8x8-v0, method: rl+bc, knowledge: [get_key, open_door, go_to_goal]}
  - {id: doorkey-8x8-kgrl-kg1kg2, label: PPO-KGRL (KG1+KG2), env: MiniGrid-DoorKey-8x8-v0, method: kgrl, knowledge: [get_key, open_door]}
  - {id: doorkey-8x8-kgrl-kg3, label: PPO-KGRL (KG3), env: MiniGrid-DoorKey-8x8-v0, method: kgrl, knowledge: [go_to_goal]}
  - {id: doorkey-8x8-kgrl-kg1kg2kg3, label: PPO-KGRL (KG1+KG2+KG3), env: MiniGrid-DoorKey-8x8-v0, method: kgrl, knowledge: [get_key, open_door, go_to_goal]}
