"""A report labels each training budget as the paper's only where the paper gives one (Fetch, appendix A.2.5)."""

from __future__ import annotations

import json
from pathlib import Path

from kgrl.reproduce.report import Sweep, header_md


def _sweep(tmp_path: Path, scale: float, cells: list[tuple[str, int]]) -> Sweep:
    tasks = [
        {
            "cell_id": f"c{i}",
            "seed": 0,
            "group": env,
            "label": "M",
            "run_dir": f"runs/c{i}",
            "status": "done",
            "env": env,
            "overrides": {"timesteps": frames},
        }
        for i, (env, frames) in enumerate(cells)
    ]
    record = tmp_path / "sweeps" / f"e_x{scale:g}.json"
    record.parent.mkdir(parents=True, exist_ok=True)
    record.write_text(json.dumps({"experiment": "e", "title": "E", "budget_scale": scale, "tasks": tasks}))
    return Sweep(tmp_path, record)


def test_minigrid_budgets_are_kgrls_and_fetch_budgets_the_papers(tmp_path: Path) -> None:
    cells = [("MiniGrid-DoorKey-8x8-v0", 1_000_000), ("MiniGrid-DoorKey-8x8-v0", 0), ("FetchReach-v4", 20_000)]
    header = "\n".join(header_md(_sweep(tmp_path, 1, cells)))
    assert "DoorKey-8x8 1,000,000 frames, kgrl's preset budgets (the paper gives none)" in header
    assert "FetchReach 20,000 frames, the paper's (its appendix A.2.5)" in header
    assert "paper's protocol" not in header and "paper's budgets" not in header


def test_envs_that_share_a_label_are_listed_together(tmp_path: Path) -> None:
    cells = [("MiniGrid-Empty-5x5-v0", 50_000), ("MiniGrid-Unlock-v0", 500_000), ("MiniGrid-Unlock-v0", 250_000)]
    header = "\n".join(header_md(_sweep(tmp_path, 1, cells)))
    assert "budgets: Empty-5x5 50,000, Unlock 250,000 or 500,000 frames, kgrl's preset budgets" in header


def test_a_fetch_budget_other_than_the_papers_is_not_called_the_papers(tmp_path: Path) -> None:
    header = "\n".join(header_md(_sweep(tmp_path, 1, [("FetchPickAndPlace-v4", 200_000)])))
    assert "FetchPickAndPlace 200,000 frames, kgrl's preset budgets (the paper gives none)" in header


def test_a_scaled_sweep_says_what_its_budgets_are_a_fraction_of(tmp_path: Path) -> None:
    cells = [("FetchPickAndPlace-v4", 50_000), ("MiniGrid-Unlock-v0", 50_000)]
    header = "\n".join(header_md(_sweep(tmp_path, 0.05, cells)))
    assert "FetchPickAndPlace 50,000 frames, 0.05 times the paper's (its appendix A.2.5)" in header
    assert "Unlock 50,000 frames, 0.05 times kgrl's preset budgets" in header
    assert "times the experiment's" in header and "times the paper's protocol" not in header
