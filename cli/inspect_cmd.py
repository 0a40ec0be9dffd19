"""``corruptkit inspect``: rows per split / modality / mode, K statistics, K histograms (PNG)."""

from __future__ import annotations

from pathlib import Path

import click

from corruptkit.cli._common import echo_json, runtime_errors


def default_plots(path: str | Path) -> Path:
    """``DIR_inspect/`` beside the dataset folder: pictures inside it would break readers that take
    every file of the folder (Hugging Face ``load_dataset("parquet", data_dir=DIR)``)."""
    p = Path(path).resolve()
    return p.with_name(f"{p.name}_inspect")


@click.command("inspect")
@click.argument("path", type=click.Path(exists=True, file_okay=False))
@click.option("--plots", "plots", type=click.Path(file_okay=False), default=None,
              help="Folder for the K histograms (default: PATH_inspect/ beside the dataset, so no reader sees them).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@runtime_errors
def inspect_cmd(path: str, plots: str | None, as_json: bool) -> None:
    """Summarise a generated dataset and plot a K histogram per mode."""
    from corruptkit.shards.inspect import summarise, write_histograms

    summary = summarise(path)
    pngs = write_histograms(path, plots or default_plots(path))
    summary["histograms"] = [str(p) for p in pngs]
    if as_json:
        echo_json(summary)
        return
    header = ("split", "modality", "mode", "rows", "K mean", "K std", "K min", "K p50", "K max")
    rows = []
    for split, sp in summary["splits"].items():
        for modality, mo in sp["modalities"].items():
            for mode, st in mo["modes"].items():
                rows.append((split, modality, mode, str(st["rows"]), f"{st['K_mean']:.2f}", f"{st['K_std']:.2f}",
                             f"{st['K_min']:.2f}", f"{st['K_p50']:.2f}", f"{st['K_max']:.2f}"))
            rows.append((split, modality, "(all)", str(mo["rows"]), "", "", "", "", ""))
    widths = [max(len(r[i]) for r in (header, *rows)) for i in range(len(header))]
    for r in (header, tuple("-" * w for w in widths), *rows):
        click.echo("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
    click.echo(f"{summary['rows']} rows; {len(pngs)} K histograms in {Path(pngs[0]).parent if pngs else '-'}")
