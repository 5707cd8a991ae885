"""Shared test fixtures: paths to the real sensor data in ../shared/fixtures (skip when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# As the CLI does (occ_ingest/cli.py), before anything imports numba: OpenMP, not the too-old TBB.
os.environ.setdefault("NUMBA_THREADING_LAYER", "omp")


def _caches_off_a_read_only_home() -> None:
    """A read-only HOME (some CI agents, .ci/any_runner): the caches kept under it (matplotlib's,
    the built-in sample's) go to a temporary folder instead, so the suite runs the same."""
    home = Path.home()
    if os.access(home, os.W_OK):
        return
    import tempfile

    caches = Path(tempfile.mkdtemp(prefix="occ-ingest-test-caches-"))
    os.environ.setdefault("MPLCONFIGDIR", str(caches / "matplotlib"))
    os.environ.setdefault("OCC_INGEST_CACHE", str(caches / "occ-ingest"))


_caches_off_a_read_only_home()

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO.parent / "shared" / "fixtures"


def fixture_path(relative: str) -> Path:
    """Path of a real-data fixture; skips the test when ../shared/fixtures lacks it."""
    path = FIXTURES / relative
    if not path.exists():
        pytest.skip(f"real-data fixture {relative} not available")
    return path


@pytest.fixture
def run_cli(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """Run ``occ-ingest ARGS`` in-process; returns (exit code, stdout, stderr).

    At 80 columns, the width rich gives captured output when ``COLUMNS`` is not set: the tests'
    text assertions must not depend on the width of the terminal (or runner) the suite runs in."""
    from occ_ingest.cli import main

    monkeypatch.setenv("COLUMNS", "80")

    def run(*args: object) -> tuple[int, str, str]:
        code = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return code, out, err

    return run


def verify_rrd(path: Path) -> str:
    """Run ``rerun rrd verify`` on ``path`` (skip without the rerun CLI); assert it passes and
    return what it printed."""
    import subprocess

    from occ_ingest.errors import DependencyError
    from occ_ingest.view.viewer import rerun_cli_path

    try:
        exe = rerun_cli_path("the test")
    except DependencyError:
        pytest.skip("rerun CLI not installed")
    done = subprocess.run(
        [str(exe), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    return done.stdout + done.stderr
