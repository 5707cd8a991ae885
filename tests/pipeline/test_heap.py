"""glibc's mmap threshold is fixed for a conversion: large temporaries stay mapped (peak memory).

Each check runs in a fresh interpreter: the setting is process-wide and made once.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import textwrap

import pytest

from occ_ingest.execution import heap
from tests.conftest import REPO

pytestmark = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's malloc only"
)

# How many bytes of a 6 MiB block glibc maps on its own pages after a 16 MiB mapped block was freed
# (which raises glibc's own threshold to 16 MiB); mallinfo2's hblkhd = bytes in mapped blocks.
_PROBE = textwrap.dedent(
    """
    import ctypes, sys
    import numpy as np
    from occ_ingest.execution import heap

    class MallInfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in (
            "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
            "fordblks", "keepcost")]

    libc = ctypes.CDLL(None)
    if not hasattr(libc, "mallinfo2"):
        print("no-mallinfo2"); sys.exit()
    libc.mallinfo2.restype = MallInfo2
    if sys.argv[1] == "fixed":
        print("set" if heap.map_large_blocks() else "refused")
    else:
        print("default")
    big = np.ones(16 << 20, np.uint8)
    del big
    before = libc.mallinfo2().hblkhd
    block = np.ones(6 << 20, np.uint8)
    print(libc.mallinfo2().hblkhd - before)
    """
)


def _python(script: str, *args: str) -> str:
    """stdout of ``script`` in a fresh interpreter that imports this checkout."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-c", script, *args], capture_output=True, text=True, check=True, env=env
    )
    return done.stdout


def _probe(mode: str) -> tuple[str, int]:
    lines = _python(_PROBE, mode).split()
    if lines[0] == "no-mallinfo2":
        pytest.skip("this glibc has no mallinfo2 (before 2.33)")
    return lines[0], int(lines[1])


def test_a_fixed_threshold_keeps_large_blocks_mapped() -> None:
    _, default_mapped = _probe("default")
    assert default_mapped == 0  # glibc's own rule: the 6 MiB block comes from the heap
    state, fixed_mapped = _probe("fixed")
    assert state == "set"
    assert fixed_mapped >= 6 << 20


def test_the_setting_is_made_once_and_keeps_its_outcome() -> None:
    first = heap.map_large_blocks()
    assert heap.map_large_blocks() is first
    assert first  # glibc accepts the threshold


def test_a_conversion_sets_it() -> None:
    """The frame worker sets it: in the parent and in every worker process that unpickles one."""
    script = textwrap.dedent(
        """
        import pickle
        from unittest import mock
        import numpy as np
        from occ_ingest.execution import heap
        from occ_ingest.pipeline.voxelize import FrameWorker, VoxelizeConfig
        with mock.patch.object(heap, "map_large_blocks") as called:
            worker = FrameWorker(source=None, poses=np.eye(4)[None], config=VoxelizeConfig(poses="file"))
            print(called.call_count)
            pickle.loads(pickle.dumps(worker))  # as a worker process receives it
            print(called.call_count)
        """
    )
    assert _python(script).split()[-2:] == ["1", "2"]
