"""Plots: learning curves from SB3's CSV log."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd


def plot_learning_curve(csv_path: str | Path, out_path: str | Path, title: str = "") -> Path | None:
    """Mean episode return (and success rate, if logged) against frames. None if nothing was logged."""
    csv_path, out_path = Path(csv_path), Path(out_path)
    if not csv_path.is_file() or csv_path.stat().st_size == 0:
        return None
    df = pd.read_csv(csv_path)
    if "rollout/ep_rew_mean" not in df or "time/total_timesteps" not in df:
        return None
    df = df.dropna(subset=["rollout/ep_rew_mean"])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(df["time/total_timesteps"], df["rollout/ep_rew_mean"], label="mean episode return")
    if "rollout/success_rate" in df and df["rollout/success_rate"].notna().any():
        ax.plot(df["time/total_timesteps"], df["rollout/success_rate"], label="success rate")
    ax.set_xlabel("frames")
    ax.set_ylabel("training episodes (last 100)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out_path, dpi=120)
    plt.close(fig)
    return out_path
