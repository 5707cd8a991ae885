"""Property: random corruption of a small valid scan/label/poses/calib/times set never ends in a
traceback or a large allocation; ``stu`` either succeeds or prints one ``error:`` line (exit 1)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.robustness.helpers import SEQ, assert_one_error, make_stu, snapshot, stu_args, traced

TARGETS = (
    "velodyne/000000.bin",
    "velodyne/000001.bin",
    "labels/000001.label",
    "poses.txt",
    "calib.txt",
    "times.txt",
)
ALLOCATION_BOUND = 512 * 2**20
"""Peak traced allocation of one run (a frame's grids are ~100 MB; a 65536-id dense vote would be 256 GiB)."""


@pytest.fixture(scope="module")
def valid_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_stu(tmp_path_factory.mktemp("valid"), scans=2, points=200).parent


def _corrupt(path: Path, action: str, where: float, data: bytes) -> None:
    content = bytearray(path.read_bytes())
    at = int(where * len(content))
    if action == "truncate":
        content = content[:at]
    elif action == "overwrite":
        content[at : at + len(data)] = data
    elif action == "insert":
        content[at:at] = data
    else:  # replace the whole file by random bytes of the same size
        content = bytearray((data * (len(content) // len(data) + 1))[: len(content)])
    path.write_bytes(bytes(content))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    target=st.sampled_from(TARGETS),
    action=st.sampled_from(["truncate", "overwrite", "insert", "replace"]),
    where=st.floats(0.0, 1.0),
    data=st.binary(min_size=1, max_size=64),
)
def test_random_corruption_never_crashes(
    valid_set: Path, run_cli, target: str, action: str, where: float, data: bytes
) -> None:  # type: ignore[no-untyped-def]
    work = Path(tempfile.mkdtemp(prefix="corrupt-"))
    try:
        root = work / "in"
        shutil.copytree(valid_set, root)
        _corrupt(root / SEQ / target, action, where, data)
        before = snapshot(root)
        code, err, peak = traced(run_cli, *stu_args(root, work / "out", "--frames", "0:1"))
        assert peak < ALLOCATION_BOUND, peak
        if code != 0:
            assert_one_error(code, err)
        assert snapshot(root) == before
    finally:
        shutil.rmtree(work)
