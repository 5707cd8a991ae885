"""Scene generation: anomalies, classes, street geometry and the drift metric."""

from __future__ import annotations

import numpy as np
import pytest

from occ_ingest.errors import InputError
from occ_ingest.simulation import drift
from occ_ingest.simulation.mesh import ANOMALY, CLASS_ID
from occ_ingest.simulation.scene import LANE_OFFSET, build_scene
from occ_ingest.simulation.street import make_street


@pytest.mark.parametrize("seed", range(6))
def test_anomalies_count_size_and_placement(seed: int) -> None:
    rng = np.random.default_rng(seed)
    street = make_street(rng, 200.0)
    scene = build_scene(rng, street, (45.0, 150.0))
    assert 2 <= len(scene.anomalies) <= 5
    mesh = scene.mesh
    anomaly_tris = mesh.triangle_label == ANOMALY
    assert np.all(mesh.triangle_class[anomaly_tris] == CLASS_ID["anomaly"])
    verts = mesh.vertices[mesh.triangles[anomaly_tris].reshape(-1)]
    for anomaly in scene.anomalies:
        assert 0.3 <= anomaly.size <= 2.0
        assert 45.0 <= anomaly.s <= 150.0
        half = np.interp(anomaly.s, street.s, street.width) / 2
        assert abs(anomaly.d) < half  # on the road
        assert abs(anomaly.d - LANE_OFFSET) >= 1.0 + anomaly.size / 2 - 1e-9  # ego lane kept clear
        near = verts[np.linalg.norm(verts - np.asarray(anomaly.center), axis=1) < 2.5]
        assert len(near) > 0
        assert np.linalg.norm(near - np.asarray(anomaly.center), axis=1).max() <= 1.5 * anomaly.size


def test_street_is_curved_graded_and_bounded() -> None:
    street = make_street(np.random.default_rng(0), 300.0)
    kappa = street.curvature(street.s)
    assert np.abs(kappa).max() <= 1 / 60 + 1e-3
    assert np.abs(kappa).max() > 1 / 200  # it does curve
    assert np.abs(street.grade_slope(street.s)).max() < 0.05
    assert street.width.min() >= 9.0 and street.width.max() <= 14.0
    # to_world keeps lateral distances: the normal is a unit vector.
    a = street.to_world(np.array([100.0]), np.array([0.0]), np.array([0.0]))
    b = street.to_world(np.array([100.0]), np.array([5.0]), np.array([0.0]))
    assert np.linalg.norm(b - a) == pytest.approx(5.0)


def _poses(n: int) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.arange(n) * 1.0
    return poses


def test_drift_metric_golden_values() -> None:
    gt = _poses(101)
    assert drift(gt, gt).translation == pytest.approx(0.0, abs=1e-12)
    scaled = gt.copy()
    scaled[:, 0, 3] *= 1.02  # 2 % scale error -> 2 % translation drift, no rotation drift
    report = drift(scaled, gt)
    assert report.translation == pytest.approx(0.02, rel=1e-6)
    assert report.rotation_deg_per_m == pytest.approx(0.0, abs=1e-9)
    assert report.path_length == pytest.approx(100.0)
    assert report.final_translation_error == pytest.approx(2.0)
    with pytest.raises(InputError, match="pose arrays must both be"):
        drift(gt[:5], gt)
