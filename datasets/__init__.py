"""Scene sources: synthetic scene, readers, BEV encoders (installed as corruptkit.datasets)."""
