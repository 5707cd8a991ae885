"""Options that the commands reading predictions (``eval``, ``view``, ``render``) share, declared once."""

from __future__ import annotations

from typing import Annotated

import typer

FromLogitsOption = Annotated[
    bool,
    typer.Option(
        "--from-logits",
        help="Score 'logits' with OccOoD's anomaly-sensitive score (as `occ-ingest eval` does).",
    ),
]
DatasetLabelMapOption = Annotated[
    str | None,
    typer.Option("--label-map", help="Label map name or YAML (default: from the dataset)."),
]
