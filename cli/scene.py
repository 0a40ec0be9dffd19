"""``corruptkit scene``: render a built-in synthetic driving scene and write a preview.

    corruptkit scene [--seed N] [--frame K] [--out DIR] [--height H --width W] [--beams B]

Writes camera.png, semantics.png, depth.png, bev.png, bev_labels.png and preview.png to DIR and
prints a one-line summary.
"""

from __future__ import annotations

from pathlib import Path

import click

from corruptkit.cli._common import atomic_write, png_bytes, runtime_errors


@click.command("scene")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Which street.")
@click.option("--frame", "frame_index", type=click.IntRange(min=0), default=0, show_default=True,
              help="Position along the route (the ego advances 2 m per frame).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="scene-out", show_default=True,
              help="Folder for the pictures (created if missing).")
@click.option("--height", type=click.IntRange(min=8), default=160, show_default=True, help="Camera height in pixels.")
@click.option("--width", type=click.IntRange(min=8), default=704, show_default=True, help="Camera width in pixels.")
@click.option("--beams", type=click.IntRange(1, 512), default=64, show_default=True, help="LiDAR beams.")
@runtime_errors
def scene(seed: int, frame_index: int, out_dir: str, height: int, width: int, beams: int) -> None:
    """Render a built-in synthetic driving scene and write a preview."""
    from corruptkit.datasets import synthetic
    from corruptkit.datasets.preview import pictures

    frame = synthetic.render(seed, frame=frame_index, camera_size=(height, width), beams=beams)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pics = pictures(frame)
    for name, img in pics.items():
        atomic_write(out / f"{name}.png", png_bytes(img))
    _, occ = frame.bev()
    classes = frame.labels["box_classes"]
    click.echo(
        f"{frame.frame_id}: camera {width}x{height}, {frame.points.shape[0]} LiDAR points, "
        f"BEV {100 * occ.mean():.1f}% occupied, {classes.count('vehicle')} vehicles and "
        f"{classes.count('pedestrian')} pedestrians within 60 m -> {out}/ ({', '.join(f'{k}.png' for k in pics)})"
    )
