"""What every `opal-pipe` command module shares: the error exit and the common options."""

from __future__ import annotations

from pathlib import Path

import typer

STORE_OPTION = typer.Option(Path("stores"), "--store", help="artifact store folder (also holds the MLflow DB)")
STORE_URI_OPTION = typer.Option("stores", "--store", help="artifact store: a folder (also holds the MLflow DB), or a URI "
                                "every node can reach (s3://, gs://, hdfs://, file://)")
TRACKING_OPTION = typer.Option(None, "--tracking-uri", help="MLflow tracking URI (default: SQLite in the store)")
SET_OPTION = typer.Option(None, "--set", help="override a workflow key: --set reward.rounds=5 (repeatable)")


def fail(message: str, code: int = 2) -> None:
    """Print `error: message` in red on stderr and exit with `code` (2: bad input)."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)
