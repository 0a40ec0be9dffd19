"""``corruptkit verify``: re-render rows from their recipes; check bytes, K, schema and checksums."""

from __future__ import annotations

import click

from corruptkit.cli._common import echo_json, runtime_errors


@click.command("verify")
@click.argument("path", type=click.Path(exists=True, file_okay=False))
@click.option("--sample", type=click.IntRange(min=1), default=None, help="Re-render N random rows per dataset (default: all).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the row sample.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@click.option("--no-progress", is_flag=True, help="No progress bar on stderr.")
@runtime_errors
def verify(path: str, sample: int | None, seed: int, as_json: bool, no_progress: bool) -> None:
    """Re-render rows from source + seed + params and check them bit for bit.

    Exits 1 and lists the sample ids (or shard names) of every mismatch.
    """
    from corruptkit.shards.verify import verify_dataset

    reports = verify_dataset(path, sample=sample, seed=seed, progress=not no_progress)
    ok = all(r.ok for r in reports)
    if as_json:
        echo_json({"ok": ok, "datasets": [r.to_dict() for r in reports]})
    else:
        for r in reports:
            status = "OK" if r.ok else f"{len(r.problems)} MISMATCHES"
            click.echo(f"{r.folder}: {status}: {r.shards} shards checksummed, {r.rows} rows, {r.rerendered} re-rendered")
            for what, why in r.problems:
                click.echo(f"  {what}: {why}")
    if not ok:
        bad = sorted({w for r in reports for w in r.bad_ids})
        raise click.ClickException(f"verification failed for {len(bad)} sample(s)/shard(s): {', '.join(bad[:20])}{' ...' if len(bad) > 20 else ''}")
