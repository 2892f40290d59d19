import kgrl
from kgrl.experiments.config import resolve_config
from kgrl.experiments.inspect import explain_run, export_run
from kgrl.experiments.runner import train

short = {"timesteps": 2_048, "n_envs": 4, "eval_episodes": 5}  # to try it, not to learn
cfg = resolve_config("MiniGrid-Unlock-v0", overrides=short)
source, _ = train(cfg, "runs/python/unlock", progress_bar=False)
export_run(source, "unlock", "python-unlock.kgrl")  # the Unlock agent, as knowledge
kept = ["python-unlock.kgrl", "go_to_goal"]
reuse = resolve_config("MiniGrid-DoorKey-8x8-v0", overrides={**short, "knowledge": kept})
run_dir, result = train(reuse, "runs/python/reuse", progress_bar=False)  # paper Figure 5
model = kgrl.load(run_dir / "model.zip", knowledge=[*kept, "get_key"])  # a rule added
model.policy.set_inner(False)  # act with the knowledge alone (paper Table 2)
out = explain_run(run_dir, animate=False)  # the weights over one episode (paper Figure 4)
print({name: len(w) for name, w in out.traces[0].weights.items()})  # a weight a step
