"""corruptkit command-line interface (installed as corruptkit.cli)."""
