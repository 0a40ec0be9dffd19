"""The ``corruptkit`` command: a click group whose sub-commands live one per file in this package.

Sub-commands are imported only when invoked, so ``corruptkit --help`` stays fast.
"""

from __future__ import annotations

import importlib
import importlib.util

import click

from corruptkit._version import __version__

#: command name -> "module:attribute" inside corruptkit.cli
COMMANDS: dict[str, str] = {
    "render": "corruptkit.cli.render:render",
    "catalog": "corruptkit.cli.catalog_cmd:catalog_cmd",
    "scene": "corruptkit.cli.scene:scene",
    "generate": "corruptkit.cli.generate:generate",
    "inspect": "corruptkit.cli.inspect_cmd:inspect_cmd",
    "verify": "corruptkit.cli.verify:verify",
    "train": "corruptkit.cli.train:train",
    "evaluate": "corruptkit.cli.evaluate:evaluate",
    "export": "corruptkit.cli.export:export",
    "score": "corruptkit.cli.score:score",
}

HELP = {
    "render": "Corrupt one frame and write the corrupted frame, mask heat map, panel and JSON record.",
    "catalog": "Print the mode catalog as a table (or --json).",
    "scene": "Render a built-in synthetic driving scene and write a preview.",
    "generate": "Generate a corrupted dataset as Parquet shards.",
    "inspect": "Summarise a generated dataset and plot K histograms.",
    "verify": "Re-render rows from their recipes and check bytes, K, schema and checksums.",
    "train": "Train the VG-SAF reference model (perception or fusion stage).",
    "evaluate": "Evaluate a trained VG-SAF checkpoint on held-out seeds.",
    "export": "Export corrupted frames per mode and level in KITTI-C / nuScenes-C layout, with masks and params.",
    "score": "Robustness scores (CE, mCE, RR, mRR) of a model's per-(mode, level) score table.",
}


class LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return [name for name, target in COMMANDS.items() if importlib.util.find_spec(target.split(":")[0])]

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = COMMANDS.get(cmd_name)
        if target is None:
            return None
        module, attr = target.split(":")
        if importlib.util.find_spec(module) is None:
            return None
        return getattr(importlib.import_module(module), attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, HELP.get(name, "")) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="corruptkit")
def main() -> None:
    """corruptkit: camera and LiDAR corruptions with honest damage masks and target severity."""

