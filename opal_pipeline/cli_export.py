"""`opal-pipe export WORKFLOW --cell CELL --format minari|d4rl|parquet --out PATH`: the CLI glue
for opal_pipeline.export.

It finds the cell's dataset, reward and relabel artifacts in the store (the sweep must have
run that far: `opal-pipe sweep WORKFLOW --until relabel` is enough) and writes the dataset
with the learned reward as its rewards, or (``--what reward-model``) the reward model as one
TorchScript file.  Nothing is trained or relabelled here: the rewards are the relabel
stage's, byte for byte.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

from opal_pipeline.cli_common import fail
from opal_pipeline.config.yaml_source import ConfigError
from opal_pipeline.data.schema import DatasetError

WHATS = ("dataset", "reward-model")


def _cell_artifacts(sweep, store: Path, cell_name: str):
    """(cell, {stage: Artifact}) of the named cell; exits 2 naming what is missing."""
    from opal_pipeline.orchestration.dag import build_dag
    from opal_pipeline.store.artifact_store import ArtifactStore

    dag = build_dag(sweep)
    cells = {c.experiment.name: c for c in dag.cells}
    cell = cells.get(cell_name)
    learned = sorted(name for name, c in cells.items() if "relabel" in c.nodes)
    if cell is None:
        fail(f"--cell: no cell '{cell_name}' in {sweep.source}; cells with a learned reward: {', '.join(learned)}")
    if "relabel" not in cell.nodes:
        fail(f"--cell: '{cell_name}' trains on the baseline reward '{cell.experiment.method}', not a learned "
              f"one; cells with a learned reward: {', '.join(learned)}")
    opened = {}
    for stage in ("dataset", "reward", "relabel"):
        opened[stage] = ArtifactStore(store).open(stage, cell.nodes[stage])
        if opened[stage] is None:
            fail(f"{store}: the {stage} stage of '{cell_name}' has not run (no artifact {cell.nodes[stage][:12]}); "
                  f"run `opal-pipe sweep {sweep.source} --until relabel --store {store}` first")
    return cell, opened


def export(
    workflow: Path = typer.Argument(..., help="the workflow YAML the sweep ran"),
    cell: str = typer.Option(..., "--cell", help="a cell with a learned reward, e.g. TASK/METHOD/ALGO/seed0"),
    out: Path = typer.Option(..., "--out", help="file to write (a Minari datasets root folder for minari)"),
    fmt: str = typer.Option("parquet", "--format", help="minari, d4rl or parquet (--what dataset)"),
    what: str = typer.Option("dataset", "--what", help="dataset (with the learned reward) or reward-model"),
    dataset_id: Optional[str] = typer.Option(None, "--dataset-id", help="Minari id (default TASK-METHOD-seedN-v0)"),
    store: Path = typer.Option(Path("stores"), "--store", help="artifact store folder"),
    set_: Optional[List[str]] = typer.Option(None, "--set", help="a workflow override the sweep ran with"),
) -> None:
    """Write a cell's relabelled dataset (minari, d4rl or parquet) or its reward model (TorchScript)."""
    from opal_pipeline.config.workflow import load_sweep
    from opal_pipeline.export.datasets import FORMATS

    if what not in WHATS:
        fail(f"--what: got '{what}'; expected one of {', '.join(WHATS)}")
    if what == "dataset" and fmt not in FORMATS:
        fail(f"--format: got '{fmt}'; expected one of {', '.join(FORMATS)}")
    try:
        sweep = load_sweep(workflow, set_ or [])
    except ConfigError as err:
        fail(str(err))
    found, artifacts = _cell_artifacts(sweep, store, cell)
    try:
        written = (_export_reward_model if what == "reward-model" else _export_dataset)(
            sweep, found, artifacts, fmt, out, dataset_id)
    except (DatasetError, FileExistsError, ValueError) as err:
        fail(str(err))
    typer.echo(f"{written}: {what} of {cell}" + (f" ({fmt})" if what == "dataset" else " (TorchScript)"))


def _provenance(sweep, cell, artifacts) -> dict:
    return {"task": sweep.task_ref(cell.experiment.task), "cell": cell.experiment.name, "workflow": sweep.source,
            "relabel_key": artifacts["relabel"].key, "reward_key": artifacts["reward"].key}


def _export_dataset(sweep, cell, artifacts, fmt: str, out: Path, dataset_id: Optional[str]) -> Path:
    from opal_pipeline.data.schema import read_parquet
    from opal_pipeline.export.datasets import write_d4rl, write_minari, write_parquet_export
    from opal_pipeline.stages.dataset import DATASET_FILE
    from opal_pipeline.stages.relabel import REWARDS_FILE, read_rewards

    data = read_parquet(artifacts["dataset"].file(DATASET_FILE))
    rewards = read_rewards(artifacts["relabel"].file(REWARDS_FILE))
    if fmt == "parquet":
        write_parquet_export(data, rewards, out, _provenance(sweep, cell, artifacts))
        return out
    if fmt == "d4rl":
        write_d4rl(data, rewards, out)
        return out
    e = cell.experiment
    ref = sweep.task_ref(e.task)
    env_id = ref["env"] if isinstance(ref, dict) and ref["env"] != "none" and ".py:" not in ref["env"] else None
    dataset_id = dataset_id or f"{e.task}-{e.method}-seed{e.seed}-v0"
    folder = write_minari(data, rewards, out, dataset_id, env_id,
                          description=json.dumps(_provenance(sweep, cell, artifacts), sort_keys=True))
    typer.echo(f"open it with: MINARI_DATASETS_PATH={Path(out).resolve()} python -c \"import minari; "
               f"print(minari.load_dataset('{dataset_id}'))\"")
    return folder


def _export_reward_model(sweep, cell, artifacts, fmt: str, out: Path, dataset_id: Optional[str]) -> Path:
    from opal_pipeline.export.reward_model import write_reward_model
    from opal_pipeline.stages.reward import MODEL_SPEC_FILE, load_reward_model

    model = load_reward_model(artifacts["reward"].path, cell.experiment.round)
    spec = json.loads((artifacts["reward"].path / MODEL_SPEC_FILE).read_text())
    write_reward_model(model, {**spec, **_provenance(sweep, cell, artifacts)}, out)
    return out


def register(app: typer.Typer) -> None:
    """Add `export` to `app`."""
    app.command("export")(export)
