"""Environment factories: MiniGrid, Fetch and any Gymnasium id."""

from kgrl.envs.factory import (
    EnvSpec,
    ImageIndexObs,
    check_env_id,
    is_fetch,
    is_minigrid,
    make_env,
    make_single_env,
)

__all__ = ["EnvSpec", "ImageIndexObs", "check_env_id", "is_fetch", "is_minigrid", "make_env", "make_single_env"]
