"""``corruptkit export``: corrupted frames per mode and level in the KITTI-C / nuScenes-C layout.

    corruptkit export --source kitti:DIR|nuscenes:DIR|synthetic --out DIR [--levels 1-5]
                      [--modes camera,lidar/range_dropout,...] [--n N] [--seed S] [--workers W]
    corruptkit export --verify DIR
"""

from __future__ import annotations

import sys
from collections import defaultdict

import click

from corruptkit.cli._common import echo_json, runtime_errors


@click.command("export")
@click.option("--source", default=None, help="synthetic | kitti:DIR | nuscenes:DIR (any corruptkit source spec).")
@click.option("--out", "out", default=None, type=click.Path(file_okay=False), help="Output folder (new, or an unfinished export to resume).")
@click.option("--levels", "--level", "levels", default="1-5", show_default=True, help="Benchmark levels: 1-5, 3 or 1,3,5 (--level 3 works too).")
@click.option("--modes", "modes", multiple=True,
              help="Modes (comma-separated or repeated): camera/<name>, lidar/<name>, a unique bare name, or camera / lidar for all. Default: all.")
@click.option("--n", "n", type=click.IntRange(min=1), default=None, help="Export the first N frames (default: all).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Export seed (per-frame seeds derive from it).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Worker processes (same bytes for any number).")
@click.option("--verify", "verify_dir", default=None, type=click.Path(file_okay=False, exists=True),
              help="Check a finished export against its manifest (counts and SHA-256) instead of exporting.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.option("--no-progress", is_flag=True, help="No progress line on stderr.")
@runtime_errors
def export(source, out, levels, modes, n, seed, workers, verify_dir, as_json, no_progress) -> None:
    """Export corrupted frames, 16-bit masks and replay params per (mode, level), plus a manifest.

    Run the same command again after a kill to finish the export. Frames where a level is out of the
    mode's reach are written nowhere, counted and listed at the end (and in manifest.json).
    """
    from corruptkit.export import ExportConfig, export as run, resolve_modes, verify_export
    from corruptkit.levels import parse_levels

    if verify_dir is not None:
        if source is not None or out is not None:
            raise click.UsageError("--verify DIR checks an export; give it without --source / --out")
        report = verify_export(verify_dir)
        if as_json:
            echo_json(report)
        else:
            for p in report["problems"]:
                click.echo(p, err=True)
            click.echo(f"{verify_dir}: {report['files']} files in {report['folders']} folders, "
                       f"{'OK' if report['ok'] else str(len(report['problems'])) + ' problems'}")
        if not report["ok"]:
            sys.exit(1)
        return
    if source is None or out is None:
        raise click.UsageError("give --source SPEC and --out DIR (or --verify DIR)")
    try:
        lv = parse_levels(levels)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--levels") from None
    try:
        chosen, left_out = resolve_modes(list(modes))
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--modes") from None
    config = ExportConfig(source=source, modes=chosen, levels=lv, n=n, seed=seed)
    summary = run(config, out, workers=workers, progress=not no_progress, left_out=left_out)
    for item in summary["left_out"]:
        click.echo(f"left out {item['mode']}: {item['why']}", err=True)
    if summary["missing_inputs"]:
        click.echo(f"{len(summary['missing_inputs'])} (frame, mode) pairs had no input of the mode's modality", err=True)
    if summary["unreachable"]:
        groups: dict[tuple[str, int], list[str]] = defaultdict(list)
        for u in summary["unreachable"]:
            groups[(u["mode"], u["level"])].append(u["frame_id"])
        click.echo(f"{len(summary['unreachable'])} unreachable targets (no files written for them; all listed in manifest.json):", err=True)
        for (mode, level), ids in sorted(groups.items()):
            shown = ", ".join(ids[:10]) + (f", ... ({len(ids) - 10} more)" if len(ids) > 10 else "")
            click.echo(f"  {mode} level {level}: {len(ids)} frames: {shown}", err=True)
    if as_json:
        echo_json(summary)
    else:
        click.echo(f"{summary['out']}: {summary['frames']} frames, {summary['files']} files "
                   f"({summary['written_now']} frames exported now, {summary['resumed']} kept from an earlier run), "
                   f"{len(summary['unreachable'])} unreachable targets")
