"""The Ray executor on a local Ray (2 CPUs, no dashboard): the same bytes as inline, a worker's
error reported as the one error line of its sequence."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from occ_ingest.formats.scan import write_scan
from tests.conftest import REPO
from tests.pipeline.test_multi_seq import make_root
from tests.pipeline.test_voxelize_cli import FAST, contents

RunCli = Callable[..., tuple[int, str, str]]


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"env_vars": {"PYTHONPATH": str(REPO)}})
    yield
    ray.shutdown()


def test_ray_writes_what_inline_writes(local_ray: None, run_cli: RunCli, tmp_path: Path) -> None:
    root = make_root(tmp_path / "in")
    for executor in ("inline", "ray"):
        code, _, err = run_cli(
            "voxelize", root, "--seq", "all", "--out", tmp_path / executor, "--executor", executor, *FAST
        )
        assert code == 0, err
    inline, ray = (contents(tmp_path / name) for name in ("inline", "ray"))
    inline.pop("run_summary.json"), ray.pop("run_summary.json")
    assert ray == inline and len(inline) == 48


def test_an_error_in_a_ray_task_is_one_line(local_ray: None, run_cli: RunCli, tmp_path: Path) -> None:
    root = make_root(tmp_path / "in")
    scan = root / "02" / "velodyne" / "000001.bin"
    write_scan(scan, np.full((451, 4), np.nan))  # read and gated in the Ray task
    code, _, err = run_cli(
        "voxelize", root, "--seq", "all", "--out", tmp_path / "out", "--executor", "ray", *FAST
    )
    assert code == 1
    assert [line for line in err.splitlines() if line.startswith("error")] == [
        f"error: sequence 02: {scan}: no finite points"
    ], err
    assert (tmp_path / "out" / "00" / "manifest.json").exists()
