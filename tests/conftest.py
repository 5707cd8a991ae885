"""Shared test fixtures: paths to the real sensor data in ../shared/fixtures (skip when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# As the CLI does (occ_ingest/cli.py), before anything imports numba: OpenMP, not the too-old TBB.
os.environ.setdefault("NUMBA_THREADING_LAYER", "omp")

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO.parent / "shared" / "fixtures"


def fixture_path(relative: str) -> Path:
    """Path of a real-data fixture; skips the test when ../shared/fixtures lacks it."""
    path = FIXTURES / relative
    if not path.exists():
        pytest.skip(f"real-data fixture {relative} not available")
    return path


@pytest.fixture
def run_cli(capsys: pytest.CaptureFixture[str]):  # type: ignore[no-untyped-def]
    """Run ``occ-ingest ARGS`` in-process; returns (exit code, stdout, stderr)."""
    from occ_ingest.cli import main

    def run(*args: object) -> tuple[int, str, str]:
        code = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return code, out, err

    return run
