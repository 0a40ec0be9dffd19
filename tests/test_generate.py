"""`corruptkit generate / inspect / verify` end to end: JSON on stdout and progress on stderr,
byte-identical shards across workers and engines, kill -9 and resume, refusals, one-line errors,
and the README's reader recipes (polars, DuckDB, Hugging Face datasets) run as written."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from corruptkit.cli.main import main

ARGS = ["generate", "--source", "synthetic", "--split", "train", "--n", "6", "--phase", "4", "--seed", "7",
        "--rows-per-shard", "2"]


def _shas(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.parquet"))}


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "train"
    res = _run(*ARGS, "--out", str(out), "--json")
    assert res.exit_code == 0, res.output
    return out, res


def test_generate_prints_json_on_stdout_and_progress_on_stderr(reference):
    out, res = reference
    summary = json.loads(res.stdout)  # stdout holds the JSON summary and nothing else
    assert summary["rows"] == 12 and summary["shards"] == 6 and summary["written_now"] == 12
    assert "samples/s" in res.stderr and ("ETA" in res.stderr or "elapsed" in res.stderr)
    assert len(_shas(out)) == 6


def test_two_workers_write_the_same_bytes(reference, tmp_path):
    out, _ = reference
    res = _run(*ARGS, "--out", str(tmp_path), "--workers", "2", "--no-progress")
    assert res.exit_code == 0, res.output
    assert _shas(tmp_path) == _shas(out)


def test_ray_engine_writes_the_same_bytes(reference, tmp_path):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'corruptkit[ray]')")
    out, _ = reference
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = _run(*ARGS, "--out", str(tmp_path), "--engine", "ray", "--no-progress", "--json")
    finally:
        ray.shutdown()
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["engine"] == "ray"
    assert _shas(tmp_path) == _shas(out)


def test_kill_9_then_the_same_command_finishes_the_dataset(reference, tmp_path):
    out, _ = reference
    target = tmp_path / "killed"
    cmd = [sys.executable, "-c", "from corruptkit.cli.main import main; main()", *ARGS, "--out", str(target), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and len(list(target.glob("*.parquet"))) < 2:
        time.sleep(0.02)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = _shas(target)
    assert 2 <= len(partial) < 6
    json.loads((target / "_manifest.json").read_text())  # the manifest is never half-written
    for p in target.glob("*.parquet"):  # every final name is a complete shard
        assert pq.ParquetFile(p).metadata.num_rows == 2
    res = subprocess.run(cmd[:-1] + ["--json"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["resumed_shards"] >= 2 and summary["rows"] == 12
    assert _shas(target) == _shas(out)  # nothing lost, nothing duplicated, same bytes
    assert not [p for p in target.iterdir() if p.name.startswith(".")]


def test_same_command_on_a_complete_dataset_is_a_no_op(reference):
    out, _ = reference
    before = _shas(out)
    res = _run(*ARGS, "--out", str(out), "--json", "--no-progress")
    assert res.exit_code == 0
    s = json.loads(res.stdout)
    assert s["written_now"] == 0 and s["resumed_shards"] == 6 and _shas(out) == before


def test_a_different_command_is_refused(reference, tmp_path):
    out, _ = reference
    args = [a if a != "7" else "8" for a in ARGS]
    res = _run(*args, "--out", str(out), "--no-progress")
    assert res.exit_code == 1
    assert "holds a different dataset (seed: 7 there, 8 now)" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    (tmp_path / "notes.txt").write_text("mine")
    res = _run(*ARGS, "--out", str(tmp_path), "--no-progress")
    assert res.exit_code == 1 and "is not empty (notes.txt) and holds no corruptkit manifest" in res.stderr


def test_unwritable_output_is_a_one_line_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    res = _run(*ARGS, "--out", str(blocker / "sub"), "--no-progress")
    assert res.exit_code == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error:") and "Traceback" not in res.output


def test_usage_errors():
    res = _run("generate", "--source", "synthetic", "--split", "train", "--n", "2", "--seed", "0", "--out", "x")
    assert res.exit_code == 2 and "exactly one of --phase or --epoch" in res.stderr
    res = _run("generate", "--source", "synthetic", "--split", "eval", "--n", "2", "--seed", "0", "--out", "x", "--phase", "2")
    assert res.exit_code == 2 and "--phase/--epoch apply to the train split" in res.stderr


def test_inspect_prints_counts_and_writes_histograms(reference, tmp_path):
    out, _ = reference
    res = _run("inspect", str(out), "--plots", str(tmp_path))
    assert res.exit_code == 0, res.output
    assert "train" in res.stdout and "K mean" in res.stdout and "12 rows" in res.stdout
    pngs = sorted(tmp_path.glob("K_hist_train_*.png"))
    assert pngs and all(cv2.imread(str(p)) is not None for p in pngs)
    js = json.loads(_run("inspect", str(out), "--plots", str(tmp_path), "--json").stdout)
    modes = js["splits"]["train"]["modalities"]
    assert sum(m["rows"] for m in modes.values()) == 12
    assert len(pngs) == sum(len(m["modes"]) for m in modes.values())


def test_verify_ok_then_lists_the_bad_sample(reference, tmp_path):
    out, _ = reference
    res = _run("verify", str(out), "--json")
    assert res.exit_code == 0 and json.loads(res.stdout)["ok"] is True
    assert "samples/s" in res.stderr
    import shutil

    import pyarrow as pa

    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    shard = bad / "train-00002-of-00006.parquet"
    t = pq.read_table(shard)
    rows = t.to_pylist()
    rows[0]["K"] += 1e-6  # a K that no longer matches its mask
    pq.write_table(pa.Table.from_pylist(rows, schema=t.schema), shard, compression="zstd")
    res = _run("verify", str(bad), "--sample", "12", "--no-progress")
    assert res.exit_code == 1
    assert rows[0]["sample_id"] in res.stdout and rows[0]["sample_id"] in res.stderr
    assert "sha256 differs" in res.stdout


README = Path(__file__).resolve().parents[1] / "README.md"


def _readme_reader_block() -> str:
    """The README's Python block that reads shards without corruptkit (polars, DuckDB, HF datasets)."""
    blocks = README.read_text().split("```python\n")[1:]
    for block in blocks:
        code = block.split("```", 1)[0]
        if "import polars" in code and "load_dataset" in code and "duckdb" in code:
            return code
    raise AssertionError("README has no reader recipe block")


CHECKS = textwrap.dedent(
    """
    assert len(rows) > 0 and rows[0]["mask"].dtype == np.float32
    assert abs(100 * mask.mean(dtype=np.float64) - r["K"]) <= 1e-9
    assert data.dtype == np.dtype(ex["data_dtype"]) and list(data.shape) == list(ex["data_shape"])
    print("OK", len(hf))
    """
)


def test_readme_reader_recipes_work_as_written(reference, tmp_path):
    out, _ = reference
    script = tmp_path / "recipes.py"
    script.write_text(_readme_reader_block().replace("out/train", str(out)) + CHECKS)
    env = dict(os.environ, HF_HOME=str(tmp_path / "hf"), HF_DATASETS_OFFLINE="1")
    # run outside the repository, so `datasets` is Hugging Face's and not the repo's datasets/ folder
    res = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "OK 12" in res.stdout


@pytest.mark.parametrize("source", ["bogus", "kitti:/no/such/folder"])
def test_bad_source_writes_nothing(tmp_path, source):
    out = tmp_path / "never"
    res = CliRunner().invoke(main, ["generate", "--source", source, "--split", "train", "--n", "2", "--phase", "1", "--seed", "0", "--out", str(out)])
    assert res.exit_code == 1 and len(res.output.strip().splitlines()) == 1 and "Traceback" not in res.output
    assert not out.exists()
