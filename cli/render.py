"""``corruptkit render``: corrupt one frame and write pictures plus a JSON record.

    corruptkit render --mode MODE [--K 0.6 | --K 60% | --level 3] [--input PATH] [--seed N] [--out DIR] [--json]
    corruptkit render --catalog [--input PATH] [--seed N] [--out DIR]

Without ``--input`` the built-in synthetic scene (seed 0) is used: camera modes act on its camera
frame, LiDAR modes on its BEV. With a point-cloud ``--input``, LiDAR modes that have a point-level
variant corrupt the cloud itself (written as ``.ply``); the others act on its BEV.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import click
import numpy as np

from corruptkit.cli._common import KType, atomic_write, echo_json, png_bytes, runtime_errors


def _load_frame(path: str | None) -> Any:
    if path is None:
        from corruptkit.datasets.synthetic import default_frame

        return default_frame()
    from corruptkit.datasets import load_frame

    return load_frame(path)


def _input_for(frame: Any, modality: str, source: str) -> np.ndarray:
    if modality == "camera":
        if frame.image is None:
            raise ValueError(f"{source} holds no camera image; camera modes need an image input")
        return frame.image
    if frame.points is None and getattr(frame, "image", None) is not None:
        raise ValueError(f"{source} holds no LiDAR data; LiDAR modes need a point cloud input")
    return frame.bev()[0]


def _points_variant(mode_cls: Any) -> bool:
    return "points" in mode_cls.spec.inputs  # the catalog's inputs


def _pictures(x: np.ndarray, r: Any) -> dict[str, np.ndarray]:
    from corruptkit import viz

    if r.modality == "camera":
        clean, corrupted = x, r.data
    else:
        clean = viz.bev_image(x)
        corrupted = viz.bev_image(r.extras["bev"] if "bev" in r.extras else r.data)
    heat = viz.mask_heatmap(r.mask)
    panel = viz.panel([clean, corrupted, heat], ["clean", f"{r.mode}  K={r.K:.1f}%", "mask M"])
    return {"corrupted": corrupted, "mask": heat, "panel": panel}


@click.command("render")
@click.option("--mode", "mode", default=None, help="Mode name: camera/<name>, lidar/<name>, or a unique bare name.")
@click.option("--K", "K", type=KType(), default=None, help="Target severity: a fraction (0.6) or a percentage (60%). Default: drawn from the training range.")
@click.option("--level", "level", type=click.IntRange(1, 5), default=None, help="Benchmark level 1-5 (the catalog's levels table) instead of --K.")
@click.option("--input", "input_path", default=None, help="An image, point cloud, or recording folder. Default: the built-in synthetic scene.")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="Seed of the parameter draw (default: fresh, recorded).")
@click.option("--out", "out", default="render-out", show_default=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--json", "as_json", is_flag=True, help="Print only the JSON record on stdout.")
@click.option("--catalog", "catalog_fig", is_flag=True, help="Draw every mode of both modalities on one frame.")
@runtime_errors
def render(mode: str | None, K: float | None, level: int | None, input_path: str | None, seed: int | None, out: str, as_json: bool, catalog_fig: bool) -> None:
    """Corrupt one frame; write the corrupted frame, the mask heat map, a clean | corrupted | mask
    panel (PNG) and the JSON record (mode, K_target, K, seed, params)."""
    import corruptkit as ck

    if catalog_fig:
        _render_catalog(input_path, seed if seed is not None else 0, out, as_json)
        return
    if mode is None:
        raise click.UsageError("give --mode MODE (see `corruptkit catalog`) or --catalog")
    if K is not None and level is not None:
        raise click.UsageError("give --K or --level, not both")
    try:
        cls = ck.get_mode(mode)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--mode") from None
    source = input_path or "the synthetic scene"
    frame = _load_frame(input_path)
    modality = cls.spec.modality
    use_points = modality == "lidar" and input_path is not None and frame.points is not None and _points_variant(cls)
    x = frame.points if use_points else _input_for(frame, modality, source)
    try:
        ground = {"ground_z": frame.ground_z} if use_points and frame.ground_z is not None else {}  # the source knows it
        r = ck.corrupt(x, cls.qualified, K=K, seed=seed, level=level, **ground)
    except ck.SeverityError as exc:
        raise exc.with_context(frame=getattr(frame, "frame_id", None) if input_path else None) from None
    os.makedirs(out, exist_ok=True)
    stem = Path(out) / r.mode.replace("/", "_")
    pics = _pictures(frame.bev()[0] if use_points else x, r)
    files = {}
    for name, img in pics.items():
        files[name] = f"{stem}_{name}.png"
        atomic_write(files[name], png_bytes(img))
    if use_points:
        files["cloud"] = f"{stem}_corrupted.ply"
        _write_cloud(files["cloud"], r.data)
    record = {**r.record(), "level": level, "input": input_path, "files": files}
    files["record"] = f"{stem}.json"
    atomic_write(files["record"], json.dumps(record, indent=2).encode())
    if as_json:
        echo_json(record)
    else:
        target = "sampled" if r.K_target is None else f"target {r.K_target:.2f}%"
        click.echo(f"{r.mode}: K={r.K:.2f}% ({target}), seed={r.seed} -> {files['panel']}")


def _write_cloud(path: str, points: np.ndarray) -> None:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[:, :3].astype(np.float64)))
    grey = np.repeat(np.clip(points[:, 3:4], 0, 1), 3, axis=1).astype(np.float64)
    cloud.colors = o3d.utility.Vector3dVector(grey)
    tmp = str(Path(path).with_name(f".tmp-{Path(path).name}"))
    try:
        if not o3d.io.write_point_cloud(tmp, cloud, write_ascii=False):
            raise OSError(f"{path}: open3d could not write the point cloud")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):  # a failed write leaves nothing behind
            os.unlink(tmp)


def _render_catalog(input_path: str | None, seed: int, out: str, as_json: bool) -> None:
    import corruptkit as ck
    from corruptkit import viz

    frame = _load_frame(input_path)
    os.makedirs(out, exist_ok=True)
    written: dict[str, str] = {}
    records = []
    for modality, cols in (("camera", 3), ("lidar", 3)):
        specs = ck.catalog(modality)
        try:
            x = _input_for(frame, modality, input_path or "the synthetic scene")
        except ValueError:
            continue
        tiles = [x if modality == "camera" else viz.bev_image(x)]
        masks = [viz.mask_heatmap(np.zeros(x.shape[:2] if modality == "camera" else x.shape[1:], np.float32))]
        labels = ["(a) clean"]
        for i, s in enumerate(specs):
            try:
                r = ck.corrupt(x, s.qualified, K=s.eval_K, seed=seed)
            except ck.SeverityError as exc:  # eval K beyond this frame's reach: show the nearest reachable
                r = ck.corrupt(x, s.qualified, K=min(max(s.eval_K, exc.feasible[0]), exc.feasible[1]), seed=seed)
            tiles.append(r.data if modality == "camera" else viz.bev_image(r.data))
            masks.append(viz.mask_heatmap(r.mask))
            labels.append(f"({chr(98 + i)}) {s.name}  K={r.K:.0f}%")
            records.append(r.record())
        fig = viz.grid(tiles, labels, cols)
        mfig = viz.grid(masks, [f"M {lab}" for lab in labels], cols)
        for name, img in ((f"catalog_{modality}.png", fig), (f"catalog_{modality}_masks.png", mfig)):
            written[name] = str(Path(out) / name)
            atomic_write(written[name], png_bytes(img))
    atomic_write(str(Path(out) / "catalog.json"), json.dumps(records, indent=2).encode())
    if as_json:
        echo_json({"files": written, "records": records})
    else:
        click.echo(f"catalog: {len(records)} modes at their Table II severities -> {', '.join(written.values())}")
