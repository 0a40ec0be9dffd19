"""``corruptkit generate``: a corrupted dataset as Parquet shards with a manifest (resumable)."""

from __future__ import annotations

import click

from corruptkit.cli._common import echo_json, runtime_errors


def _parse_size(ctx: click.Context, param: click.Parameter, value: str | None) -> tuple[int, int] | None:
    if value is None:
        return None
    h, sep, w = value.lower().partition("x")
    if not sep or not h.isdigit() or not w.isdigit() or not 1 <= int(h) <= 16384 or not 1 <= int(w) <= 16384:
        raise click.BadParameter(f"expected HxW, two ints in 1..16384 such as 160x704; got {value!r}")
    return int(h), int(w)


@click.command("generate")
@click.option("--source", required=True, help="synthetic | kitti:DIR | nuscenes:DIR | transfuser:DIR")
@click.option("--split", type=click.Choice(["train", "eval"]), required=True,
              help="train: curriculum sampling; eval: the held-out protocol (disjoint seeds, persistent routes).")
@click.option("--n", "n", type=click.IntRange(min=1), required=True, help="Samples per modality (one row per sample and modality).")
@click.option("--phase", type=click.IntRange(1, 4), default=None, help="Curriculum phase 1-4 (train split).")
@click.option("--epoch", type=click.FloatRange(min=1), default=None, help="Curriculum epoch, mapped to its phase (train split).")
@click.option("--seed", type=click.IntRange(min=0), required=True, help="Dataset seed.")
@click.option("--out", "out", type=click.Path(file_okay=False), required=True, help="Output folder.")
@click.option("--rows-per-shard", type=click.IntRange(min=1), default=256, show_default=True,
              help="Rows per Parquet file. With --workers N, aim for 16-20 x N shards (at least 8 x N): while the last "
                   "shards finish the other workers are idle (up to one shard's time), and processes whose rows "
                   "cost differently even out only shard by shard (400 KITTI rows on 2 workers: 1.64x with 16 "
                   "shards, 1.85x with 40). On the "
                   "synthetic source and the eval split a multiple of frames-per-route x modalities (16 by default) "
                   "keeps each route in one shard: a route split between workers has its street built (its first "
                   "frame read, eval) by each.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Processes in all, this one included (or Ray CPUs). Each builds and writes whole shards, claiming "
                   "the next one as it finishes, so size --rows-per-shard to give every worker several (see there); "
                   "with fewer shards than workers they share the row groups (32 rows) and this process writes, so "
                   "a one-shard run uses them too. Workers fork from a fork server that has the imports done "
                   "(on Linux; spawned elsewhere), one thread each.")
@click.option("--lidar-form", "lidar_form", type=click.Choice(["bev", "points", "both"]), default="bev", show_default=True,
              help="LiDAR rows: the BEV in data; the corrupted point cloud (N', 4) in data; or both (BEV in data, cloud in points).")
@click.option("--size", "size", default=None, metavar="HxW", callback=_parse_size,
              help="Bring every camera frame to H x W pixels (e.g. 160x704): the synthetic camera renders at it, "
                   "real images are decoded reduced where the target allows and resized. Default: native size.")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True)
@click.option("--recipe-only", is_flag=True, help="Store no arrays; they are regenerated from source, seed and params.")
@click.option("--with-clean", is_flag=True, help="Also store the clean input of every row.")
@click.option("--modality", "modalities", type=click.Choice(["camera", "lidar"]), multiple=True,
              help="Modalities to corrupt (repeatable; default both).")
@click.option("--frames-per-route", type=click.IntRange(min=1), default=8, show_default=True,
              help="Frames per route (synthetic streets; an eval route shares one corruption).")
@click.option("--corruptions-per-frame", type=click.IntRange(min=1), default=1, show_default=True,
              help="Train split: consecutive samples sharing one clean frame, each with its own corruption.")
@click.option("--hard-weight", type=click.FloatRange(0, 1), default=None, help="Phase 4 hard-mode mass (default from the catalog).")
@click.option("--eval-K", "eval_K", type=click.Choice(["table", "beyond"]), default="table", show_default=True,
              help="Eval split severities: Table II per mode, or drawn above each training range.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.option("--no-progress", is_flag=True, help="No progress bar on stderr.")
@runtime_errors
def generate(source, split, n, phase, epoch, seed, out, rows_per_shard, workers, engine, recipe_only, with_clean,
             modalities, frames_per_route, corruptions_per_frame, hard_weight, eval_K, as_json, no_progress, size, lidar_form) -> None:
    """Generate a corrupted dataset as Parquet shards.

    Run the same command again after a crash or kill to finish the dataset: finished shards are
    kept, nothing is lost or duplicated. A different command on a non-empty folder is refused.
    """
    from corruptkit.shards.generate import generate as run
    from corruptkit.shards.generate import reuse_freed_memory, start_fork_server
    from corruptkit.shards.plan import GenerateConfig

    if split == "train" and (phase is None) == (epoch is None):
        raise click.UsageError("a train split needs exactly one of --phase or --epoch")
    if split == "eval" and (phase is not None or epoch is not None):
        raise click.UsageError("--phase/--epoch apply to the train split; the eval split follows the held-out protocol")
    if split == "eval" and corruptions_per_frame != 1:
        raise click.UsageError("--corruptions-per-frame applies to the train split; an eval route gives every frame one corruption")
    config = GenerateConfig(
        source=source, split=split, n=n, seed=seed, phase=phase,
        epoch=None if epoch is None else float(epoch), rows_per_shard=rows_per_shard,
        recipe_only=recipe_only, with_clean=with_clean,
        modalities=tuple(modalities) if modalities else ("camera", "lidar"),
        frames_per_route=frames_per_route, corruptions_per_frame=corruptions_per_frame,
        hard_weight=hard_weight, eval_K=eval_K, size=size, lidar_form=lidar_form,
    )
    if workers > 1 and engine == "local":
        start_fork_server(config)  # the workers' server imports while this process opens the source
    reuse_freed_memory()  # this process only generates: the same allocator settings as its workers
    summary = run(config, out, workers=workers, engine=engine, progress=not no_progress)
    if as_json:
        echo_json(summary)
    else:
        click.echo(f"{summary['out']}: {summary['rows']} rows in {summary['shards']} shards, "
                   f"{summary['bytes'] / 1e6:.1f} MB ({summary['written_now']} rows written now, "
                   f"{summary['resumed_shards']} shards kept from an earlier run)")
