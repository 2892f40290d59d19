# Paper Figure 5 (section 5.1): reusing learned knowledge on DoorKey-8x8. PPO and PPO-KGRL with the
# three rules against two agents that reuse what earlier PPO-KGRL agents learned, "the inner knowledge
# policy and embeddings learned in Unlock":
# - "Unlock (reused) + KG3": the agent trained on Unlock (with KG1+KG2), exported as knowledge (its inner
#   actor and keys, `kgrl knowledge export`), with KG1 and KG2 under the keys it learned for them
#   (`with_source_knowledge`), beside go_to_goal;
# - "Unlock (reused) + Empty (reused)": the same, beside the agent trained on Empty-Random-5x5 with KG3
#   under its learned key.
# Each reusing agent reads the source agents of its own seed. Budgets: the presets' (DoorKey-8x8 1M,
# Unlock 500k, Empty-Random-5x5 100k frames). 40 evaluations during training (every 25k frames on
# DoorKey-8x8), 30 episodes each, so the frames to 0.9 are resolved to 25k.
title: "Figure 5: knowledge reuse on DoorKey-8x8"
seeds: 5
eval_points: 40
eval_curve_episodes: 30
metric: return
threshold: 0.9
notes: >-
  The paper's claim: the frames PPO-KGRL needs with the Unlock agent reused, plus the frames that trained
  the Unlock agent, are fewer than PPO-KGRL(all) needs. The frames table counts them so ("with the sources'
  frames"). The source agents' own curves are the Unlock and Empty-Random-5x5 panels.
cells:
  - {id: unlock, label: "PPO-KGRL (KG1+KG2): source", env: MiniGrid-Unlock-v0, method: kgrl,
     knowledge: [get_key, open_door], export: unlock}
  - {id: empty-random, label: "PPO-KGRL (KG3): source", env: MiniGrid-Empty-Random-5x5-v0, method: kgrl,
     knowledge: [go_to_goal], export: empty_random}
  - {id: ppo, label: PPO, env: MiniGrid-DoorKey-8x8-v0, method: rl}
  - {id: kgrl-all, label: PPO-KGRL (all), env: MiniGrid-DoorKey-8x8-v0, method: kgrl,
     knowledge: [get_key, open_door, go_to_goal]}
  - {id: reuse-unlock-kg3, label: "PPO-KGRL (Unlock reused + KG3)", env: MiniGrid-DoorKey-8x8-v0, method: kgrl,
     knowledge: ["@unlock", go_to_goal], config: {with_source_knowledge: true}}
  - {id: reuse-unlock-empty, label: "PPO-KGRL (Unlock reused + Empty reused)", env: MiniGrid-DoorKey-8x8-v0,
     method: kgrl, knowledge: ["@unlock", "@empty-random"], config: {with_source_knowledge: true}}
