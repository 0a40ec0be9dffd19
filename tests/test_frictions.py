"""Small frictions of issue 12: inspect writes its pictures beside the dataset (so Hugging Face
``load_dataset("parquet", data_dir=DIR)`` still works), an unknown source scheme lists the known ones."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
from click.testing import CliRunner

from corruptkit.cli.main import main
from corruptkit.datasets import open_source


def test_inspect_writes_beside_the_dataset_and_hf_datasets_still_loads(tmp_path):
    pytest.importorskip("datasets")
    out = tmp_path / "ds"
    run = CliRunner().invoke
    res = run(main, ["generate", "--source", "synthetic", "--split", "eval", "--n", "2", "--seed", "0", "--out", str(out),
                     "--modality", "camera", "--no-progress"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    res = run(main, ["inspect", str(out)], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    pictures = tmp_path / "ds_inspect"
    assert list(pictures.glob("K_hist_*.png")), "histograms go to DIR_inspect/ beside the dataset"
    assert not [p for p in out.rglob("*") if p.suffix == ".png"], "nothing but shards inside the dataset folder"
    script = textwrap.dedent(
        f"""
        from datasets import load_dataset
        ds = load_dataset("parquet", data_dir={str(out)!r})
        print("ROWS", sum(len(split) for split in ds.values()))
        """
    )
    env = dict(os.environ, HF_HOME=str(tmp_path / "hf"), HF_DATASETS_OFFLINE="1")
    # outside the repository, so `datasets` is Hugging Face's, not the repository's datasets/ folder
    res = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "ROWS 2" in res.stdout


def test_unknown_source_scheme_lists_the_known_ones(tmp_path):
    with pytest.raises(ValueError) as info:
        open_source("kiti:/somewhere")
    msg = str(info.value)
    assert "'kiti'" in msg and "kitti:DIR" in msg and "nuscenes:DIR" in msg and "synthetic" in msg
    res = CliRunner().invoke(main, ["export", "--source", "nuscene:/x", "--out", str(tmp_path / "o")])
    assert res.exit_code == 1 and "known:" in res.output
    # a path that merely contains a colon is still a path
    odd = tmp_path / "a:b"
    odd.mkdir()
    with pytest.raises(ValueError) as info:
        open_source(str(odd))
    assert "unknown source kind" not in str(info.value)
