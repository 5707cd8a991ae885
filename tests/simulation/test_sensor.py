"""Sensor model: beam pattern, ranges, noise, intensity and dropouts against a known wall."""

from __future__ import annotations

import numpy as np
import pytest

from occ_ingest.errors import ConfigError
from occ_ingest.simulation import mesh as m
from occ_ingest.simulation.lidar import LidarConfig, LidarSimulator, beam_directions, beam_table


def _wall_scene(distance: float, reflectivity: float) -> m.SceneMesh:
    """A 200 x 200 m wall facing the sensor at x = distance (normal -x)."""
    builder = m.MeshBuilder()
    verts = [[distance, -100, -100], [distance, 100, -100], [distance, -100, 100], [distance, 100, 100]]
    builder.add(np.array(verts), [[0, 1, 2], [1, 3, 2]], "building", reflectivity=reflectivity)
    return builder.build()


def test_beam_table_is_the_real_os1_128() -> None:
    altitude, azimuth = beam_table()
    assert altitude.shape == (128,) and azimuth.shape == (128,)
    assert np.degrees(altitude[0]) == pytest.approx(20.95)
    assert np.degrees(altitude[-1]) == pytest.approx(-21.82)
    assert np.all(np.diff(altitude) < 0)  # top beam first
    dirs = beam_directions(1024)
    assert dirs.shape == (128, 1024, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0)
    np.testing.assert_allclose(np.arcsin(dirs[:, 0, 2]), altitude)
    # Column 512 looks forward (+x) up to the beam's azimuth offset.
    az = np.degrees(np.arctan2(dirs[:, 512, 1], dirs[:, 512, 0]))
    np.testing.assert_allclose(az, -np.degrees(azimuth), atol=1e-9)


def test_wall_ranges_noise_intensity_and_dropouts() -> None:
    config = LidarConfig()
    sim = LidarSimulator(_wall_scene(10.0, 0.8), config)
    scan = sim.scan(np.eye(4), np.random.default_rng(0))
    pts = scan.points.astype(np.float64)
    rows, cols = scan.pixel[:, 0], scan.pixel[:, 1]
    dirs = beam_directions(1024)[rows, cols]
    # Only forward rays hit the wall; each point lies on its own beam.
    assert np.all(dirs[:, 0] > 0)
    ranges = np.linalg.norm(pts[:, :3], axis=1)
    np.testing.assert_allclose(pts[:, :3] / ranges[:, None], dirs, atol=1e-6)
    true_range = 10.0 / dirs[:, 0]
    residual = ranges - true_range
    assert 0.008 < residual.std() < 0.03  # 1-3 cm range noise
    assert abs(residual.mean()) < 0.002
    strong = beam_directions(1024)[..., 0] > 0.3  # within 33 m, strong returns: only random dropouts
    dropped = 1 - np.count_nonzero(dirs[:, 0] > 0.3) / np.count_nonzero(strong)
    assert 0.003 < dropped < 0.03  # ~1 % random dropouts on a bright wall at 10 m
    assert np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 1))
    dark = LidarSimulator(_wall_scene(10.0, 0.1), config).scan(np.eye(4), np.random.default_rng(0))
    assert dark.points[:, 3].mean() < 0.3 * pts[:, 3].mean()
    # Deterministic for the same generator seed.
    again = sim.scan(np.eye(4), np.random.default_rng(0))
    assert again.points.tobytes() == scan.points.tobytes()


def test_weak_far_returns_drop_out() -> None:
    far_dark = LidarSimulator(_wall_scene(80.0, 0.1)).scan(np.eye(4), np.random.default_rng(1))
    far_bright = LidarSimulator(_wall_scene(80.0, 0.9)).scan(np.eye(4), np.random.default_rng(1))
    assert len(far_dark.points) < 0.05 * len(far_bright.points)
    beyond = LidarSimulator(_wall_scene(130.0, 1.0)).scan(np.eye(4), np.random.default_rng(1))
    assert len(beyond.points) == 0  # past the 120 m maximum range


def test_lidar_config_validation() -> None:
    with pytest.raises(ConfigError, match="lidar dropout must be in"):
        LidarConfig(dropout=1.5)
    with pytest.raises(ConfigError, match="lidar ranges must satisfy"):
        LidarConfig(min_range=5, max_range=1)


def test_ideal_scan_returns_every_exact_hit_in_range() -> None:
    # A dark wall at 80 m: the real sensor fades (few returns), the ideal one returns every beam
    # whose hit lies within the 0.5-120 m range, at the exact range, with no random numbers.
    sim = LidarSimulator(_wall_scene(80.0, 0.1))
    ideal = sim.ideal_scan(np.eye(4))
    dirs = beam_directions(1024).reshape(-1, 3)
    forward = dirs[:, 0] > 0
    in_range = forward & (80.0 / np.where(forward, dirs[:, 0], 1.0) <= 120.0)
    flat = ideal.pixel[:, 0] * 1024 + ideal.pixel[:, 1]
    np.testing.assert_array_equal(flat, np.flatnonzero(in_range))
    np.testing.assert_allclose(ideal.points[:, 0], 80.0, atol=1e-4)  # on the wall, no range noise
    real = sim.scan(np.eye(4), np.random.default_rng(1))
    assert len(real.points) < 0.5 * len(ideal.points)
    assert ideal.points.tobytes() == sim.ideal_scan(np.eye(4)).points.tobytes()
    assert np.all((ideal.points[:, 3] > 0) & (ideal.points[:, 3] <= 0.1))
    # The min range gates too: of a wall at 0.3 m only the hits 0.5 m away or more return.
    near = LidarSimulator(_wall_scene(0.3, 0.9)).ideal_scan(np.eye(4)).points
    hit_range = 0.3 / np.where(forward, dirs[:, 0], 1.0)
    # Within 100 m a forward beam surely hits the 200 m wide wall; 100-120 m only some do.
    assert 0 < np.count_nonzero(forward & (hit_range >= 0.5) & (hit_range <= 100)) <= len(near)
    assert len(near) <= np.count_nonzero(forward & (hit_range >= 0.5) & (hit_range <= 120))
    assert np.linalg.norm(near[:, :3], axis=1).min() >= 0.5
