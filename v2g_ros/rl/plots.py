"""Training figures from the per-episode CSV log (matplotlib, Agg backend).

- training curve (the paper's Fig. 6): episode training reward and the day's load variance
  sigma^2 (eq. 12) against the episode, raw values and a 50-episode moving mean;
- learning diagnostics: KL per agent after the line search, CPO case counts per iteration
  (MACPO) or clip fraction (PPO), the raw violation rate before the safety layer and the cost
  with the limit d.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend must be chosen first)
import pandas as pd  # noqa: E402

SMOOTHING_EPISODES = 50


def _smooth(series: pd.Series) -> pd.Series:
    return series.rolling(SMOOTHING_EPISODES, min_periods=1).mean()


def plot_training_curve(log_path: str | Path, out_path: str | Path, title: str) -> Path:
    log = pd.read_csv(log_path)
    fig, (ax_reward, ax_variance) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    ax_reward.plot(log["episode"], log["reward"], color="tab:blue", alpha=0.3, lw=0.8, label="episode")
    ax_reward.plot(log["episode"], _smooth(log["reward"]), color="tab:blue", lw=2,
                   label=f"{SMOOTHING_EPISODES}-episode mean")
    ax_reward.set_ylabel("training reward per day\n(-(F1+F2+F3)/scale, -)")
    ax_reward.legend(loc="lower right")
    ax_reward.grid(alpha=0.3)
    ax_variance.plot(log["episode"], log["load_variance_kw2"], color="tab:red", alpha=0.3, lw=0.8, label="episode")
    ax_variance.plot(log["episode"], _smooth(log["load_variance_kw2"]), color="tab:red", lw=2,
                     label=f"{SMOOTHING_EPISODES}-episode mean")
    ax_variance.set_ylabel("grid load variance $\\sigma^2$ (kW$^2$)")
    ax_variance.set_xlabel("episode (one day in each parallel environment)")
    ax_variance.legend(loc="upper right")
    ax_variance.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return Path(out_path)


def plot_diagnostics(log_path: str | Path, out_path: str | Path, title: str, cost_limit: float | None = None) -> Path:
    log = pd.read_csv(log_path)
    episode = log["episode"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    ax_kl, ax_cases, ax_violation, ax_cost = axes.ravel()
    for column in sorted(c for c in log.columns if c.startswith("kl_agent")):
        ax_kl.plot(episode, _smooth(log[column]), lw=1.2, label=column.replace("kl_", ""))
    ax_kl.set_ylabel("KL(old || new) per update (nats)")
    ax_kl.set_title(f"KL after line search ({SMOOTHING_EPISODES}-ep. mean)")
    ax_kl.legend(fontsize=8)
    std_columns = sorted(c for c in log.columns if c.startswith("std_agent"))
    if std_columns:  # logs from before the exploration floor have no std columns
        ax_std = ax_kl.twinx()
        for column in std_columns:
            ax_std.plot(episode, log[column], ls="--", lw=1.0, alpha=0.8)
        ax_std.set_yscale("log")
        ax_std.set_ylabel("exploration std sigma (dashed, log)")
    case_columns = [c for c in log.columns if c.startswith("n_case_") and log[c].sum() > 0]
    if case_columns:
        for column in case_columns:
            ax_cases.plot(episode, _smooth(log[column]), lw=1.2, label=column.replace("n_case_", ""))
        if "line_search_accepts" in log:
            ax_cases.plot(episode, _smooth(log["line_search_accepts"]), "k--", lw=1.2, label="line-search accepts")
        ax_cases.set_ylabel("agents per iteration")
        ax_cases.set_title(f"CPO cases ({SMOOTHING_EPISODES}-ep. mean)")
    else:
        ax_cases.plot(episode, _smooth(log["clip_fraction"]), lw=1.2, label="clip fraction")
        ax_cases.set_ylabel("fraction of samples clipped (-)")
        ax_cases.set_title(f"PPO clipping ({SMOOTHING_EPISODES}-ep. mean)")
    ax_cases.legend(fontsize=8)
    ax_violation.plot(episode, log["raw_violation_rate"], alpha=0.3, color="tab:purple", lw=0.8, label="episode")
    ax_violation.plot(episode, _smooth(log["raw_violation_rate"]), color="tab:purple", lw=2, label="mean")
    ax_violation.set_ylabel("raw violation rate\n(before safety layer, fraction of agent-steps)")
    ax_violation.set_xlabel("episode")
    ax_violation.legend(fontsize=8)
    for column in sorted(c for c in log.columns if c.startswith("cost_agent")):
        ax_cost.plot(episode, _smooth(log[column]), lw=1.2, label=column.replace("cost_", ""))
    if cost_limit is not None:
        ax_cost.axhline(cost_limit, color="k", ls=":", label=f"limit d = {cost_limit:g}")
    ax_cost.set_ylabel("cost J_C (fraction of steps violated)")
    ax_cost.set_xlabel("episode")
    ax_cost.set_title(f"per-agent cost ({SMOOTHING_EPISODES}-ep. mean)")
    ax_cost.legend(fontsize=8)
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return Path(out_path)
