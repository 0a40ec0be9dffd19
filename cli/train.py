"""``corruptkit train``: train the VG-SAF reference, one stage per call.

    corruptkit train --stage perception --modality camera|lidar --out DIR [--epochs E] [--config tiny]
                     [--samples N] [--batch-size B] [--seed S] [--shards DIR] [--resume]
    corruptkit train --stage fusion --experts DIR [--experts DIR] --out DIR [...]

The paper's 140 (perception) / 100 (fusion) epoch curricula map proportionally onto ``--epochs``.
A checkpoint is written after every epoch; ``--resume`` continues a killed run from it.
"""

from __future__ import annotations

import click

from corruptkit.cli._common import echo_json, runtime_errors


@click.command("train")
@click.option("--stage", type=click.Choice(["perception", "fusion"]), required=True, help="Stage 1 (one expert) or Stage 2 (fusion on frozen experts).")
@click.option("--modality", type=click.Choice(["camera", "lidar"]), default=None, help="The expert to train (perception stage).")
@click.option("--experts", multiple=True, type=click.Path(file_okay=False), help="Fusion stage: the camera and LiDAR run folders (give twice), or one folder holding camera/ and lidar/.")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Run folder (checkpoint.pt, metrics.jsonl, settings.json).")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Epochs of this run (default: the paper's 140 / 100); the curriculum maps onto them.")
@click.option("--config", default="tiny", show_default=True, help="Model config: tiny or paper.")
@click.option("--samples", type=click.IntRange(min=1), default=64, show_default=True, help="Training scenes.")
@click.option("--val-samples", type=click.IntRange(min=1), default=16, show_default=True, help="Clean validation scenes for the normalisers (perception).")
@click.option("--batch-size", type=click.IntRange(min=1), default=8, show_default=True, help="Frames per batch (dual batches hold twice as many).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Run seed (init, order, corruption draws).")
@click.option("--scene-seed", type=click.IntRange(min=0), default=0, show_default=True, help="Base of the scene seed pools.")
@click.option("--shards", type=click.Path(exists=True, file_okay=False), default=None, help="Read clean scenes and labels from Parquet shards instead of rendering them.")
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), default=None, help="Learning rate (default 1e-3 perception, 5e-4 fusion).")
@click.option("--heatmap-het-reduction", type=click.Choice(["mean", "num_pos"]), default="mean", show_default=True,
              help="LiDAR heatmap variance term: mean over cells, or the paper's literal sum / number of objects.")
@click.option("--supervision-variance", type=click.Choice(["literal", "none", "unweighted"]), default="literal", show_default=True,
              help="LiDAR heatmap logits' focal supervision: divided by V_det as the paper writes (literal), or not (none = unweighted).")
@click.option("--cal-target", type=click.Choice(["relative", "anchored"]), default="relative", show_default=True,
              help="L_cal target: the paper's sg(log V_c) + alpha M (relative), or its clean scale frozen when Phase 2 begins (anchored).")
@click.option("--lambda-cal-scale", type=click.FloatRange(min=0), default=1.0, show_default=True, help="Factor on the curriculum's lambda_cal.")
@click.option("--attention", type=click.Choice(["full", "none", "local", "trust"]), default="full", show_default=True,
              help="Fusion stage: the attention setting to train (an ablation trained per setting).")
@click.option("--resume", is_flag=True, help="Continue from the checkpoint in --out.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@runtime_errors
def train(stage: str, modality: str | None, experts: tuple[str, ...], out: str, epochs: int | None, config: str, samples: int, val_samples: int, batch_size: int, seed: int, scene_seed: int, shards: str | None, lr: float | None, heatmap_het_reduction: str, supervision_variance: str, cal_target: str, lambda_cal_scale: float, attention: str, resume: bool, as_json: bool, quiet: bool) -> None:
    """Train one stage of the VG-SAF reference model."""
    try:
        import torch  # noqa: F401
    except ImportError:
        raise click.ClickException("training needs PyTorch: pip install 'corruptkit[torch]'") from None
    from corruptkit.torch.train import TrainSettings
    from corruptkit.torch.train import train as run

    if stage == "perception" and modality is None:
        raise click.UsageError("the perception stage needs --modality camera or --modality lidar")
    if stage == "fusion" and not experts:
        raise click.UsageError("the fusion stage needs --experts (the camera and LiDAR perception run folders)")
    if stage == "perception" and experts:
        raise click.UsageError("--experts belongs to the fusion stage")
    if stage == "fusion" and modality is not None:
        raise click.UsageError("--modality belongs to the perception stage")
    settings = TrainSettings(
        stage=stage, out=out, modality=modality, epochs=epochs, config=config, samples=samples, val_samples=val_samples,
        batch_size=batch_size, seed=seed, scene_seed=scene_seed, shards=shards, experts=tuple(experts), lr=lr,
        heatmap_het_reduction=heatmap_het_reduction, supervision_variance=supervision_variance, cal_target=cal_target,
        lambda_cal_scale=lambda_cal_scale, attention=attention,
    )
    result = run(settings, resume=resume, progress=not quiet)
    summary = {k: v for k, v in result.items() if k != "losses"}
    summary["last_loss"] = result["losses"][-1] if result["losses"] else None
    if as_json:
        echo_json(summary)
    else:
        norms = f", normalisers {result['normalisers']}" if result.get("normalisers") else ""
        click.echo(f"{stage}{' ' + modality if modality else ''}: epoch {result['epoch']}, step {result['step']} in {result['seconds']:.1f}s -> {out}{norms}")
