"""Leaderboard: a set of policies on the same held-out seeds, in the paper's flow and in flows,
disturbances and model errors not used in training."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from shoal_agents.evaluate import evaluate
from shoal_agents.policies import load_policy

# Conditions: the paper scenario as trained on, and an unseen set (per-episode randomisation
# of the current speed, disturbance and the analytic controllers' model error, and a shifted
# path), both from seeds far from training's.
UNSEEN = (
    'base = "paper"\n[randomize]\nflow_speed = [0.6, 1.6]\ndisturbance = [0.5, 1.5]\n'
    "model_error = [-0.3, 0.3]\npath_shift = 6.0\nstart_offset = 1.0\n"
)
HELD_OUT_SEED = 50_000


def leaderboard(
    policies: list[str], out: Path, *, episodes: int = 5, steps: int | None = None
) -> dict[str, Any]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    unseen = out / "unseen.toml"
    unseen.write_text(UNSEEN)
    rows = []
    for spec in policies:
        policy = load_policy(spec)
        row: dict[str, Any] = {"policy": spec}
        for cond, scenario in (("paper", "paper"), ("unseen", str(unseen))):
            r = evaluate(policy, scenario=scenario, episodes=episodes, seed=HELD_OUT_SEED,
                         steps=steps)  # fmt: skip
            row[cond] = {
                "formation_score": r.formation_score,
                "ci95": r.formation_score_ci95,
                "chattering_index": r.chattering_index,
                "control_effort": r.control_effort,
                "collisions": r.collisions,
            }
        rows.append(row)
    rows.sort(key=lambda r: -r["paper"]["formation_score"])
    lines = [
        "| policy | score, paper flow | score, unseen flows | chattering (N/s) | collisions |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        p, u = r["paper"], r["unseen"]
        lines.append(
            f"| {r['policy']} | {p['formation_score']:.3f} ± {p['ci95']:.3f} | "
            f"{u['formation_score']:.3f} ± {u['ci95']:.3f} | {p['chattering_index']:.1f} | "
            f"{p['collisions'] + u['collisions']} |"
        )
    table = "\n".join(lines) + "\n"
    (out / "leaderboard.md").write_text(table)
    result = {"episodes": episodes, "seed": HELD_OUT_SEED, "unseen_scenario": UNSEEN, "rows": rows}
    (out / "leaderboard.json").write_text(json.dumps(result, indent=2) + "\n")
    fig, ax = plt.subplots(figsize=(8, 0.6 * len(rows) + 1.5))
    names = [r["policy"] for r in rows]
    y = range(len(rows))
    for off, cond, color in ((-0.2, "paper", "tab:blue"), (0.2, "unseen", "tab:orange")):
        scores = [r[cond]["formation_score"] for r in rows]
        errors = [r[cond]["ci95"] for r in rows]
        ax.barh([i + off for i in y], scores, height=0.4, xerr=errors, color=color,
                label=f"{cond} flow")  # fmt: skip
    ax.set_yticks(list(y), names)
    ax.set_xlim(0, 1)
    ax.set_xlabel("formation-keeping score (95 % CI)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2)
    fig.tight_layout()
    fig.savefig(out / "leaderboard.png", dpi=110)
    plt.close(fig)
    return {"table": table, **result}
