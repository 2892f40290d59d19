"""SAC-KGRL's temperature while the agent follows a narrow knowledge that solves the task.

With ``entropy_of="mixture"`` SAC tunes its temperature on the mixture's entropy, which a followed knowledge
fixes below SAC's target: the temperature then grows at every update. ``entropy_of="inner"`` (the SAC
presets') tunes it on the inner policy's entropy, which the actor controls, so it stays bounded.

The first two tests compare the two settings with the agent following Pendulum's swing-up controller
throughout: the inner policy is left out of the mixture (``set_inner(False)``, Table 2's "knowledge alone"),
so the attention's early moves, which differ from seed to seed, do not decide whether the knowledge is
followed; inner_sac is off, as its handover would measure the inner policy alone. The last runs the SAC
preset as it is, where the handover keeps the controller acting until the inner policy scores as well.
"""

from __future__ import annotations

import math

import pytest

from kgrl.envs import make_env
from kgrl.experiments.build import build_model, env_spec, set_threads
from kgrl.experiments.config import resolve_config

UPDATES = 400
LEARNING_RATE = 5e-3


def _alpha_after_updates(seed: int, knowledge_alone: bool = True, **over) -> float:
    cfg = resolve_config(
        env="Pendulum-v1",
        algo="sac",
        overrides={
            "seed": seed,
            "knowledge": ["pendulum_swing_up"],
            "algo_kwargs": {"learning_rate": LEARNING_RATE, "learning_starts": 100, "batch_size": 64, "gamma": 0.99},
            "policy_kwargs": {"net_arch": [32, 32], "key_query_arch": [16]},
            **over,
        },
    )
    set_threads(cfg.compute.threads)
    env = make_env(env_spec(cfg), n_envs=1, seed=seed)
    try:
        model = build_model(cfg, env)
        if knowledge_alone:
            model.policy.set_inner(False)
        model.learn(100 + UPDATES)
        if not knowledge_alone:  # the claim is about the agent following the controller
            assert not model.handover_open
        return math.exp(float(model.log_ent_coef.detach()))
    finally:
        env.close()


def test_with_the_mixtures_entropy_the_temperature_grows_while_the_swing_up_controller_is_followed():
    # The failure the inner entropy removes, shown on this very task: Adam moves log(alpha) by at most about
    # the learning rate per update, so 400 updates at 5e-3 can take alpha from 1 to about 7. The
    # controller's bang-bang torques have a far lower entropy than the target, its PD near the top a
    # higher one, so alpha rises in most updates, not all; above 2.5 it rose in nearly three of four.
    assert _alpha_after_updates(0, entropy_of="mixture", inner_sac=False) > 2.5


@pytest.mark.parametrize("seed", [0, 1])
def test_with_the_inner_policys_entropy_the_temperature_stays_bounded(seed):
    # Where the inner policy has no weight its entropy does not count, so the temperature stays at its
    # start (1); the knowledge's spread, which the actor cannot change, cannot move it.
    alpha = _alpha_after_updates(seed, entropy_of="inner", inner_sac=False)
    assert 0.5 < alpha < 1.5


@pytest.mark.parametrize("seed", [0, 1])
def test_the_sac_presets_temperature_stays_bounded_while_the_handover_keeps_the_controller_acting(seed):
    # The preset as it is: the inner policy keeps its attention weight and is trained apart (inner_sac), and
    # the controller acts in every training episode while the handover is closed. The temperature is the
    # inner step's (shared_temperature), tuned on the inner policy's entropy, which starts above the target
    # and which that step drives towards it from above: alpha falls, by at most a factor of about e^2 in 400
    # updates at 5e-3, and must not rise above its start, 1. With the mixture's entropy and SAC's own
    # temperature instead, on top of this same preset, it rises above 1 on both seeds.
    alpha = _alpha_after_updates(seed, knowledge_alone=False)
    assert 1e-3 < alpha < 1.0
