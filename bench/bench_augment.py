"""Placement accuracy of ``occ-ingest augment`` under monocular depth error, on simulated objects.

Simulates a sequence (``--scans``, ``--seed``) and writes edited-frame ground truth
(``occ_ingest.simulation.edited``: one extra object on the road per frame, 10-25 m ahead) for
``--objects`` frames spread over three distance buckets, plus the tests' two objects (8 scans,
seed 3, frames 0 and 5: a 0.8 m sphere at 20 m and a 0.49 m high box at 15 m; ``--no-test-objects``
leaves them out). Each object gets the pseudo-depth of a
network that is affine in inverse depth (``pseudo_inverse_depth`` with gamma 1, 0.3 % pixel noise)
plus one degradation at a time: a low-frequency error (its smooth field, ``bias``), edges smeared
over k pixels (``smear_edges``), or both. Phase 2 (the SVR depth fit, ``align_object``) runs once
per object and condition; both liftings (``lift_object``: ``per-pixel``, the paper's, and
``robust``) then run on the same alignment.

Figures per object: IoU of the inserted surface voxels (robust: the visible surface, without the
thickness fill) against the object's visible ground-truth voxels and their centroid error (m);
IoU of all inserted voxels against the whole solid object (``all``); the depth-scale path
(``ground``, ``fit-kept``: the road contact agrees with the depth fit, ``fallback``); the measured
edge width (px). Per condition: the range over objects, the worst per-object IoU
difference robust - per-pixel, the objects at IoU >= 0.5 and centroid <= 0.3 m.

What the IoU can reach: the object's true distances lifted exactly give IoU 1 (the ground truth
is made that way); the script also prints, per object, the IoU of the true surface lifted with a
uniform range error of 0.5 % and 1 % and with 0.3 % pixel noise: how far a small object's IoU
falls for errors below one voxel (the voxel quantisation, not the lifting).

``--methods`` instead compares the two depth fits (``svr``, ``scale-shift``) with per-pixel lifting
on three pseudo-depth models (bench/README.md, Augment, "Depth fits").

    PYTHONPATH=$PWD python bench/bench_augment.py [--scans 40] [--seed 5] [--objects 9] [--methods]
                                                  [--no-test-objects]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from occ_ingest.augment import placement as aug
from occ_ingest.calib.kitti import read_calib
from occ_ingest.formats.scan import read_scan
from occ_ingest.grid import SEMANTIC_KITTI_GRID as GRID
from occ_ingest.simulation import SimulationConfig, simulate_sequence
from occ_ingest.simulation.edited import (
    centroid_error,
    pseudo_inverse_depth,
    read_object_voxels,
    smear_edges,
    voxel_iou,
    write_edited_frames,
)

BUCKETS = ((10.0, 15.0), (15.0, 20.0), (20.0, 25.0))
CONDITIONS = {  # name: (low-frequency error, edge smearing in pixels)
    "ideal (noise only)": (0.0, 0),
    "1 % low-frequency": (0.01, 0),
    "3 % low-frequency": (0.03, 0),
    "edges smeared 1 px": (0.0, 1),
    "edges smeared 2 px": (0.0, 2),
    "edges smeared 3 px": (0.0, 3),
    "2 % low-freq. + 2 px": (0.02, 2),
    "3 % low-freq. + 3 px": (0.03, 3),
}
MODELS = {"gamma": {}, "affine": {"gamma": 1.0}, "noisy": {"bias": 0.01, "noise": 0.003}}
TEST_CONFIG, TEST_FRAMES = SimulationConfig(scans=8, seed=3), (0, 5)
"""tests/augment/conftest.py's simulation and edited frames."""


def _objects(args: argparse.Namespace, tmp: Path) -> tuple[Path, list[int]]:
    config = SimulationConfig(scans=args.scans, seed=args.seed)
    seq = simulate_sequence(tmp, "1", config=config)
    frames = np.linspace(0, args.scans - 1, args.objects).astype(int).tolist()
    per = -(-args.objects // len(BUCKETS))
    for b, bucket in enumerate(BUCKETS):
        chosen = tuple(frames[b * per : (b + 1) * per])
        if chosen:
            write_edited_frames(seq, chosen, config, distance=bucket, seed=args.seed)
    return seq, frames


def _cases(args: argparse.Namespace, tmp: Path) -> list[tuple[str, Path, int]]:
    """(name, sequence folder, frame) of every object: the bench's, then the tests' two."""
    seq, frames = _objects(args, tmp / "bench")
    cases = [(f"b{frame}", seq, frame) for frame in frames]
    if args.test_objects:
        test_seq = simulate_sequence(tmp / "tests", "1", config=TEST_CONFIG)
        write_edited_frames(test_seq, TEST_FRAMES, TEST_CONFIG)
        cases += [(f"t{frame}", test_seq, frame) for frame in TEST_FRAMES]
    return cases


def _quantisation(case: dict[str, Any], K: np.ndarray, T_cam_lidar: np.ndarray) -> str:
    """IoU of the object's true surface lifted with a 0.5 % and 1 % range error, 0.3 % noise."""
    v, u = np.nonzero(case["mask"])
    pixels, truth = np.c_[u, v], case["edited"][v, u].astype(np.float64)
    noise = 1 + 0.003 * np.random.default_rng(0).standard_normal(len(truth))
    ious = [
        voxel_iou(
            aug.voxelize(aug.lift_pixels(pixels, truth * factor, K, T_cam_lidar), GRID), case["visible"]
        )
        for factor in (1.0, 1.005, 1.01, noise)
    ]
    return " ".join(f"{iou:4.2f}" for iou in ious)


def _load(seq: Path, frame: int) -> dict[str, Any]:
    import cv2

    folder = seq / "ground_truth" / "edited" / f"{frame:06d}"
    visible, solid = read_object_voxels(folder)
    edited = np.load(folder / "depth_edited.npy")
    mask = np.asarray(cv2.imread(str(folder / "mask.png"), cv2.IMREAD_GRAYSCALE)) > 0
    return {
        "depth": np.load(folder / "depth.npy"),
        "edited": edited,
        "mask": mask,
        "visible": visible,
        "all": solid,
        "scan": read_scan(seq / "velodyne" / f"{frame:06d}.bin"),
        "distance": float(np.median(edited[mask])),
    }


def _path(anchor: Any) -> str:
    """``ground`` (the contact's scale), ``fit-kept`` (the contact agrees with the depth fit, kept
    as it is), ``fallback`` (no usable contact), ``-`` (per-pixel lifting)."""
    if anchor is None:
        return "-"
    if anchor.path == "ground":
        return "ground"
    return "fit-kept" if "agrees" in str(anchor.reason) else "fallback"


def lifting_table(args: argparse.Namespace) -> None:
    rows = []
    bounds = {}
    with tempfile.TemporaryDirectory(prefix="bench-augment-") as tmp:
        for name, seq, frame in _cases(args, Path(tmp)):
            calib = read_calib(seq / "calib.txt")
            K, T_cam_lidar = aug.camera_of_projection(calib.P0, calib.T_cam_lidar)
            case = _load(seq, frame)
            bounds[name] = (case["distance"], len(case["visible"]), _quantisation(case, K, T_cam_lidar))
            for condition, (low, smear) in CONDITIONS.items():
                rng = np.random.default_rng(frame)
                maps = [
                    smear_edges(
                        pseudo_inverse_depth(d, rng, gamma=1.0, bias=low, noise=0.003, field_seed=frame),
                        d,
                        smear,
                    )
                    for d in (case["depth"], case["edited"])
                ]
                start = time.process_time()
                alignment = aug.align_object(case["scan"], K, T_cam_lidar, case["mask"], maps[0], maps[1])
                fit_s = time.process_time() - start
                for lifting in ("per-pixel", "robust"):
                    start = time.process_time()
                    placed = aug.lift_object(
                        alignment, case["scan"], K, T_cam_lidar, case["mask"], GRID, lifting=lifting
                    )
                    rows.append(
                        {
                            "object": name,
                            "distance": case["distance"],
                            "condition": condition,
                            "lifting": lifting,
                            "iou": voxel_iou(placed.surface_voxels, case["visible"]),
                            "centroid": centroid_error(placed.surface_voxels, case["visible"]),
                            "iou_all": voxel_iou(placed.voxels, case["all"]),
                            "voxels": len(placed.voxels) / len(case["visible"]),
                            "path": _path(placed.anchor),
                            "edge": "-" if placed.edge is None else str(placed.edge.px),
                            "cpu": fit_s + time.process_time() - start,
                        }
                    )
    print(
        "what the IoU can reach: the true surface lifted exactly, with a 0.5 % / 1 % range error, 0.3 % noise"
    )
    print(f"{'object':>6} {'dist':>5} {'gt vox':>6} exact 0.5%  1%   noise")
    for name, (distance, voxels, ious) in bounds.items():
        print(f"{name:>6} {distance:5.1f} {voxels:6d} {ious}")
    print(
        f"\n{'object':>6} {'dist':>5} {'condition':<22} {'lifting':<9} IoU  cen m IoU-all vox/gt "
        "path      edge cpu s"
    )
    for r in rows:
        print(
            f"{r['object']:>6} {r['distance']:5.1f} {r['condition']:<22} {r['lifting']:<9} {r['iou']:4.2f} "
            f"{r['centroid']:5.2f} {r['iou_all']:7.2f} {r['voxels']:7.2f} {r['path']:<9} {r['edge']:>4} "
            f"{r['cpu']:4.1f}"
        )
    print(
        f"\nper condition, over the {len(bounds)} objects (IoU and centroid: surface vs visible ground truth)"
    )
    print(
        "| pseudo-depth | lifting | IoU | centroid error | IoU solid vs all | ground / fit kept / fallback "
        "| edge px | worst IoU - per-pixel | IoU >= 0.5 and <= 0.3 m |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for condition in CONDITIONS:
        base = {
            r["object"]: r["iou"] for r in rows if r["condition"] == condition and r["lifting"] == "per-pixel"
        }
        for lifting in ("per-pixel", "robust"):
            sel = [r for r in rows if r["condition"] == condition and r["lifting"] == lifting]
            iou = [r["iou"] for r in sel]
            cen = [r["centroid"] for r in sel]
            alls = [r["iou_all"] for r in sel]
            paths = "/".join(
                str(sum(r["path"] == p for r in sel)) for p in ("ground", "fit-kept", "fallback")
            )
            edges = sorted({r["edge"] for r in sel})
            good = sum(r["iou"] >= 0.5 and r["centroid"] <= 0.3 for r in sel)
            robust = lifting == "robust"
            worst = min(r["iou"] - base[r["object"]] for r in sel)
            print(
                f"| {condition} | {lifting} | {min(iou):.2f}-{max(iou):.2f} | "
                f"{min(cen):.2f}-{max(cen):.2f} m | {min(alls):.2f}-{max(alls):.2f} | "
                f"{paths if robust else '-'} | {'/'.join(edges) if robust else '-'} | "
                f"{f'{worst:+.3f}' if robust else '-'} | {good}/{len(sel)} |"
            )


def methods_table(args: argparse.Namespace) -> None:
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-augment-") as tmp:
        seq, frames = _objects(args, Path(tmp))
        calib = read_calib(seq / "calib.txt")
        K, T_cam_lidar = aug.camera_of_projection(calib.P0, calib.T_cam_lidar)
        per = -(-args.objects // len(BUCKETS))
        for index, frame in enumerate(frames):
            case = _load(seq, frame)
            for model, params in MODELS.items():
                rng = np.random.default_rng(frame)
                maps = [
                    pseudo_inverse_depth(d, rng, field_seed=frame, **params)
                    for d in (case["depth"], case["edited"])
                ]
                for method in aug.METHODS:
                    start = time.perf_counter()
                    placed = aug.place_object(
                        case["scan"], K, T_cam_lidar, case["mask"], maps[0], maps[1], GRID,
                        method=method, lifting="per-pixel",  # type: ignore[arg-type]
                    )  # fmt: skip
                    seconds = time.perf_counter() - start
                    truth = case["edited"][placed.pixels[:, 1], placed.pixels[:, 0]]
                    rows.append(
                        {
                            "bucket": BUCKETS[index // per],
                            "model": model,
                            "method": method,
                            "abs_rel": float(np.mean(np.abs(placed.distance - truth) / truth)),
                            "iou": voxel_iou(placed.voxels, case["visible"]),
                            "centroid": centroid_error(placed.voxels, case["visible"]),
                            "seconds": seconds,
                        }
                    )
    print(f"{'bucket':>9} {'model':>6} {'method':>11} {'AbsRel':>7} {'IoU':>5} {'cen m':>6} {'s':>5}")
    for bucket in BUCKETS:
        for model in MODELS:
            for method in aug.METHODS:
                sel = [
                    r for r in rows if r["bucket"] == bucket and r["model"] == model and r["method"] == method
                ]
                if not sel:
                    continue
                med = {
                    k: statistics.median(r[k] for r in sel) for k in ("abs_rel", "iou", "centroid", "seconds")
                }
                print(
                    f"{bucket[0]:>4g}-{bucket[1]:<4g} {model:>6} {method:>11} {med['abs_rel']:7.4f} "
                    f"{med['iou']:5.2f} {med['centroid']:6.2f} {med['seconds']:5.2f}"
                )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scans", type=int, default=40)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--objects", type=int, default=9)
    parser.add_argument("--methods", action="store_true", help="compare svr and scale-shift instead")
    parser.add_argument(
        "--no-test-objects",
        dest="test_objects",
        action="store_false",
        help="leave out the tests' two objects",
    )
    args = parser.parse_args()
    (methods_table if args.methods else lifting_table)(args)


if __name__ == "__main__":
    main()
