"""Plot a behaviour run's training curve (evaluation return vs env steps) from its progress.json.

    python scripts/plot_behaviour_curve.py hopper opal_pipeline/data/behaviour_policies/hopper/progress.json \
        docs/behaviour/hopper-sac-curve.png

A level added from another run has its own curve, progress-<level>.json (e.g. HalfCheetah's
expert: docs/behaviour/halfcheetah-expert-sac-curve.png).

The title names the machine from the provenance.json beside progress.json (a shipped level
folder), else this machine's CPU model.
"""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from opal_pipeline.data.behaviour_library import read_expert_return, read_levels, read_provenance  # noqa: E402
from opal_pipeline.data.d4rl_recipes import MEDIUM_BAND, MEDIUM_FRACTION, PUBLISHED_1M_BAND, get_behaviour_env  # noqa: E402
from opal_pipeline.reporting.results_data import cpu_model  # noqa: E402



def added_level(progress_path: Path) -> str | None:
    """'expert' for progress-expert.json: the curve of a level added from another run
    (stages/behaviour.add_levels); None for the folder's own progress.json."""
    stem = progress_path.stem
    return stem.removeprefix("progress-") if stem.startswith("progress-") else None


def chosen_levels(progress_path: Path) -> dict[str, int]:
    """{level: checkpoint step} of the levels this curve's run gave, from the levels.json beside it."""
    own = added_level(progress_path)

    def from_this_run(name: str, level: dict) -> bool:
        return name == own if own else "run" not in level

    return {name: int(level["step"]) for name, level in read_levels(progress_path.parent).items()
            if from_this_run(name, level)}


def machine_of(progress_path: Path) -> str:
    """The machine the provenance.json beside progress.json names for this curve's run, else
    this CPU's model."""
    provenance = read_provenance(progress_path.parent)
    own = added_level(progress_path)
    if own:
        provenance = provenance.get("levels", {}).get(own, {}).get("run", {})
    return provenance.get("cpu") or cpu_model()


def main(env: str, progress_path: str, out: str) -> None:
    spec = get_behaviour_env(env)
    progress = json.loads(Path(progress_path).read_text())
    machine = machine_of(Path(progress_path))
    steps = np.array([e["step"] for e in progress["evaluations"]])
    returns = [np.array(e["returns"]) for e in progress["evaluations"]]
    mean = np.array([r.mean() for r in returns])
    std = np.array([r.std() for r in returns])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, mean, marker="o", ms=3, label="SAC eval return (deterministic, 5 episodes)")
    ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    expert = read_expert_return(Path(progress_path).parent) or spec.published_expert
    ax.axhline(MEDIUM_FRACTION * expert, color="C1", ls="--", label=f"medium threshold: 1/3 of {expert:.0f}")
    ax.axhspan(MEDIUM_BAND[0] * expert, MEDIUM_BAND[1] * expert, color="C1", alpha=0.08, label=f"medium band {100 * MEDIUM_BAND[0]:.0f}-{100 * MEDIUM_BAND[1]:.0f}%")
    if env in PUBLISHED_1M_BAND:
        low, high = PUBLISHED_1M_BAND[env]
        ax.axhspan(low, high, color="C2", alpha=0.08, label="published SAC within 1M steps (CleanRL to Tianshou)")
    levels = chosen_levels(Path(progress_path))
    for name, step in levels.items():
        ax.axvline(step, color="C3", ls=":", lw=1)
        ax.annotate(f"{name} (step {step:,})", (step, ax.get_ylim()[1]), fontsize=7, rotation=90,
                    va="top", ha="right", color="C3")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return")
    ax.set_title(f"{spec.env_id} SAC, {progress['step']:,} steps in {progress['wall_s'] / 3600:.2f} h\n"
                 + "\n".join(textwrap.wrap(machine, 80)),
                 fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)


if __name__ == "__main__":
    main(*sys.argv[1:4])
