"""``corruptkit catalog``: the mode catalog as a table or JSON."""

from __future__ import annotations

import click

from corruptkit.catalog import catalog
from corruptkit.cli._common import echo_json


def _k(lo: float, hi: float) -> str:
    return f"{lo:g}" if lo == hi else f"{lo:g}-{hi:g}"


@click.command("catalog")
@click.option("--json", "as_json", is_flag=True, help="Print the catalog as JSON.")
@click.option("--modality", type=click.Choice(["camera", "lidar"]), default=None, help="Only one modality.")
def catalog_cmd(as_json: bool, modality: str | None) -> None:
    """Print the mode catalog (paper Tables S1, S2 and II)."""
    specs = catalog(modality)
    if as_json:
        echo_json([s.to_dict() for s in specs])
        return
    header = ("mode", "scope", "train K %", "eval K %", "hard", "analogue")
    rows = [(s.qualified, s.scope, _k(*s.train_K), f"{s.eval_K:g}", "yes" if s.hard else "", s.analogue) for s in specs]
    widths = [max(len(str(r[i])) for r in (header, *rows)) for i in range(len(header))]
    for r in (header, tuple("-" * w for w in widths), *rows):
        click.echo("  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip())
