"""Shared fixtures (real MiniGrid states with objects placed where a test wants them) and the layers.

Each test carries the marker of the folder it lives in, ``unit``, ``integration`` or ``learning``
(pyproject.toml describes them), unless it names a layer itself: ``make test-fast`` selects by marker.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Door, Goal, Key
from minigrid.minigrid_env import MiniGridEnv

with contextlib.suppress(ImportError):  # it registers its envs on import: before any test's registry snapshot
    import gymnasium_robotics  # noqa: F401

th.set_num_threads(1)  # small nets on 2 cores: threads only add overhead

_ids = itertools.count()
LAYERS = ("unit", "integration", "learning")
_HERE = Path(__file__).parent


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark each test with its folder's layer (a test outside the layer folders is refused by name), then
    put the slow ones first.

    pytest-xdist hands the tests out in this order, one at a time to whichever worker is free under the
    Makefile's ``--maxschedchunk 1`` (its default sends chunks, and a worker can be left with a queue while
    another idles). With the longest first, the short ones fill the gaps at the end; in collection order a
    page of the docs or a learning test started last would run alone on one core while the others wait.
    """
    for item in items:
        if any(item.get_closest_marker(layer) for layer in LAYERS):
            continue  # a test that names its layer (a learning test in a unit file)
        parts = Path(item.path).relative_to(_HERE).parts
        if len(parts) < 2 or parts[0] not in LAYERS:
            raise pytest.UsageError(f"{item.nodeid}: a test belongs in tests/unit, tests/integration or tests/learning")
        item.add_marker(parts[0])
    items.sort(key=_slowness)  # stable: within a rank, collection order


def _slowness(item: pytest.Item) -> int:
    """0 for the slowest kinds (a docs page run in order, a learning test), 1 for the other expensive ones."""
    if item.get_closest_marker("learning") or item.nodeid.startswith("tests/integration/test_docs_run.py::test_page"):
        return 0
    return 1 if item.get_closest_marker("expensive") else 2


class PlacedEnv(MiniGridEnv):
    """A walled room with the agent and objects exactly where a test puts them.

    :param objects: ``(kind, (x, y), state)`` with kind ``key``, ``door`` or ``goal``; a door's state is
        ``open``, ``closed`` or ``locked``.
    """

    def __init__(
        self,
        objects: Sequence[tuple[str, tuple[int, int], str | None]] = (),
        agent: tuple[int, int] = (4, 7),
        agent_dir: int = 3,
        carrying: str | None = None,
        size: int = 9,
        **kwargs,
    ):
        self.placed = list(objects)
        self.start = (agent, agent_dir)
        self.start_carrying = carrying
        super().__init__(
            mission_space=MissionSpace(mission_func=lambda: "test"), grid_size=size, max_steps=50, **kwargs
        )

    def _gen_grid(self, width: int, height: int) -> None:
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        for kind, (x, y), state in self.placed:
            if kind == "key":
                self.grid.set(x, y, Key("yellow"))
            elif kind == "goal":
                self.grid.set(x, y, Goal())
            elif kind == "door":
                self.grid.set(x, y, Door("yellow", is_open=state == "open", is_locked=state == "locked"))
            else:
                raise ValueError(kind)
        self.agent_pos, self.agent_dir = np.array(self.start[0]), self.start[1]
        self.mission = "test"

    def reset(self, **kwargs):
        # MiniGridEnv.reset empties the agent's hands after building the grid.
        out = super().reset(**kwargs)
        if self.start_carrying == "key":
            self.carrying = Key("yellow")
            out = (self.gen_obs(), out[1])
        return out


def placed_env_id(objects=(), agent=(4, 7), agent_dir=3, carrying=None) -> str:
    """Register a MiniGrid id for one placed scenario, so the real env factory can build it."""
    env_id = f"MiniGrid-KgrlPlaced{next(_ids)}-v0"
    gym.register(
        env_id,
        entry_point=PlacedEnv,
        kwargs=dict(objects=objects, agent=agent, agent_dir=agent_dir, carrying=carrying),
    )
    return env_id


@pytest.fixture
def placed():
    return placed_env_id


@pytest.fixture(autouse=True)
def _restore_registries():
    """Each test leaves the knowledge registry (regulations included) and Gymnasium's as it found them (as
    Gymnasium's own registration tests do): what it registers is gone afterwards, what it replaced is back."""
    from kgrl.knowledge import registry

    knowledge = registry.snapshot()
    envs = dict(gym.registry)
    yield
    registry.restore(knowledge)
    for env_id in set(gym.registry) - set(envs):
        del gym.registry[env_id]
    gym.registry.update(envs)
