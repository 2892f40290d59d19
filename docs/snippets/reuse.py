import kgrl
from kgrl.experiments.config import resolve_config
from kgrl.experiments.inspect import explain_run, export_run
from kgrl.experiments.runner import train

short = {"timesteps": 2_048, "n_envs": 4, "eval_episodes": 5}  # to try it; the presets train real agents
source, _ = train(resolve_config("MiniGrid-Unlock-v0", overrides=short), "runs/unlock", progress_bar=False)
export_run(source, "unlock", "unlock.kgrl")  # the Unlock agent, as knowledge
reuse = resolve_config("MiniGrid-DoorKey-8x8-v0", overrides={**short, "knowledge": ["unlock.kgrl", "go_to_goal"]})
run_dir, result = train(reuse, "runs/reuse", progress_bar=False)  # paper Figure 5: an earlier agent reused
model = kgrl.load(run_dir / "model.zip", knowledge=["unlock.kgrl", "go_to_goal", "get_key"])  # a rule added
model.policy.set_inner(False)  # act with the knowledge alone (paper Table 2)
out = explain_run(run_dir, animate=False)  # the weights over one episode (paper Figure 4)
print({name: len(w) for name, w in out.traces[0].weights.items()})  # one weight per step and name
