"""A short simulated sequence shared by the simulation tests (made once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from occ_ingest.simulation import SimulationConfig, simulate_sequence

SHORT = SimulationConfig(scans=6, seed=3, image_scale=0.2)


@pytest.fixture(scope="session")
def short_sequence(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """OUT/1/ of a 6-scan simulation with images (cast at quarter resolution) and ground truth."""
    root = tmp_path_factory.mktemp("sim")
    return simulate_sequence(root, "1", config=SHORT)
