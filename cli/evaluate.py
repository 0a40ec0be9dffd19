"""``corruptkit evaluate``: the held-out evaluation suite of a trained fusion run.

    corruptkit evaluate CHECKPOINT_DIR --out DIR [--routes R] [--frames F] [--seed S] [--json]

Writes Table II (modes.md/json/png), attention vs K, median waypoint L1 vs K under the four attention
settings, V_wp vs K, evaluation.json (with the paper's claims as booleans) and evaluation.md.
"""

from __future__ import annotations

import click

from corruptkit.cli._common import echo_json, runtime_errors


@click.command("evaluate")
@click.argument("checkpoint_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Output folder for tables, plots and evaluation.json.")
@click.option("--routes", type=click.IntRange(min=1), default=8, show_default=True, help="Held-out routes.")
@click.option("--frames", type=click.IntRange(min=1), default=4, show_default=True, help="Frames per route.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the evaluation draws.")
@click.option("--scene-seed", type=click.IntRange(min=0), default=0, show_default=True, help="Base of the evaluation seed pool.")
@click.option("--batch-size", type=click.IntRange(min=1), default=8, show_default=True, help="Frames per forward pass.")
@click.option("--json", "as_json", is_flag=True, help="Print v_ratio and the claims as JSON on stdout.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@runtime_errors
def evaluate(checkpoint_dir: str, out: str, routes: int, frames: int, seed: int, scene_seed: int, batch_size: int, as_json: bool, quiet: bool) -> None:
    """Evaluate the fusion run in CHECKPOINT_DIR on held-out seeds."""
    try:
        import torch  # noqa: F401
    except ImportError:
        raise click.ClickException("evaluation needs PyTorch: pip install 'corruptkit[torch]'") from None
    from corruptkit.torch.evaluate import EvalSettings
    from corruptkit.torch.evaluate import evaluate as run

    result = run(checkpoint_dir, out, EvalSettings(routes=routes, frames=frames, seed=seed, scene_base=scene_seed, batch_size=batch_size), progress=not quiet)
    claims = {k: v for k, v in result["claims"].items() if k != "detail"}
    if as_json:
        echo_json({"v_ratio": result["v_ratio"], "claims": claims, "out": out})
        return
    held = ", ".join(f"{k}={'yes' if v else 'no'}" for k, v in claims.items())
    click.echo(f"evaluated {result['scenes']} held-out scenes in {result['seconds']:.0f}s -> {out}/evaluation.md ({held})")
