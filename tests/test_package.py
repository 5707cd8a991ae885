import subprocess
import sys
from pathlib import Path

import calib
import converters
import occ_ingest

from .conftest import REPO


def test_packages_resolve_to_this_project() -> None:
    for module in (occ_ingest, calib, converters):
        assert Path(module.__file__).resolve().parent.parent == REPO


def test_version_and_help(run_cli) -> None:
    code, out, _ = run_cli("--version")
    assert code == 0 and out.strip() == f"occ-ingest {occ_ingest.__version__}"
    code, out, _ = run_cli("--help")
    assert code == 0 and "check" in out


def test_console_process_exit_code_and_one_line_error(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "occ_ingest", "check", str(tmp_path / "missing")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [f"error: {tmp_path / 'missing'}: not a folder"]
    assert "Traceback" not in result.stderr


def test_debug_shows_traceback(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "occ_ingest", "--debug", "check", str(tmp_path / "missing")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode != 0 and "Traceback" in result.stderr


def test_usage_error_exits_2_without_traceback(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "occ_ingest", "check", "--bogus"], capture_output=True, text=True, check=False
    )
    assert result.returncode == 2
    assert "No such option" in result.stderr and "Traceback" not in result.stderr
