"""``corruptkit score``: Robo3D's robustness scores (CE, mCE, RR, mRR) of a model's score table.

    corruptkit score --results FILE [--baseline FILE] [--clean SCORE] [--percent] [--format markdown|json]
"""

from __future__ import annotations

import click

from corruptkit.cli._common import echo_json, runtime_errors


@click.command("score")
@click.option("--results", "results", required=True, type=click.Path(dir_okay=False, exists=True),
              help="The model's scores: CSV (mode,level,score; a row clean,,SCORE) or JSON {mode: {level: score}}.")
@click.option("--baseline", "baseline", default=None, type=click.Path(dir_okay=False, exists=True),
              help="The reference model's scores (same layout), for CE and mCE.")
@click.option("--clean", "clean", type=float, default=None, help="The model's clean score, for RR and mRR (overrides a clean row).")
@click.option("--percent", is_flag=True, help="Scores are in percent (0-100) rather than fractions (0-1).")
@click.option("--format", "fmt", type=click.Choice(["markdown", "json"]), default="markdown", show_default=True)
@runtime_errors
def score(results: str, baseline: str | None, clean: float | None, percent: bool, fmt: str) -> None:
    """Print CE / mCE (against --baseline) and RR / mRR (against the clean score) per mode."""
    from corruptkit.metrics import read_scores, robustness, to_markdown

    model = read_scores(results)
    base = read_scores(baseline) if baseline else None
    if base is None and clean is None and model.clean is None:
        raise click.UsageError("give --baseline FILE (for CE / mCE) or a clean score (--clean or a 'clean' row) for RR / mRR")
    r = robustness(model, base, clean=clean, full=100.0 if percent else 1.0)
    if fmt == "json":
        echo_json(r.to_dict())
    else:
        click.echo(to_markdown(r))
