"""Checkpoints are read with ``torch.load(weights_only=True)``: a crafted pickle runs nothing, a
malformed file is a one-line error, and a real checkpoint still round-trips."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

from corruptkit.torch.train.schedule import make_optimizer, make_scheduler  # noqa: E402
from corruptkit.torch.train.state import CHECKPOINT, load_checkpoint, save_checkpoint, torch_generator  # noqa: E402


class _Payload:
    """Unpickling this calls ``os.system(command)``: what a hostile checkpoint would carry."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self) -> tuple:
        return (os.system, (self.command,))


def _hostile(run_dir: Path, marker: Path, *, legacy: bool) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    payload = {"format": 1, "model": {}, "settings": {"stage": "fusion"}, "evil": _Payload(f"touch {marker}")}
    if legacy:  # a bare pickle (torch.load's pre-zip format)
        (run_dir / CHECKPOINT).write_bytes(pickle.dumps(payload, protocol=2))
    else:
        torch.save(payload, run_dir / CHECKPOINT)


@pytest.mark.parametrize("legacy", [False, True], ids=["torch-zip", "bare-pickle"])
def test_a_pickle_that_would_run_code_runs_nothing(tmp_path: Path, legacy: bool) -> None:
    marker = tmp_path / "marker"
    # the payload really is live: a plain pickle.loads would run it
    pickle.loads(pickle.dumps(_Payload(f"touch {tmp_path / 'control'}")))
    assert (tmp_path / "control").exists()

    _hostile(tmp_path / "run", marker, legacy=legacy)
    with pytest.raises(ValueError, match=r"not a loadable corruptkit checkpoint \(read with weights_only=True") as info:
        load_checkpoint(tmp_path / "run")
    assert "\n" not in str(info.value) and "system" in str(info.value)  # names what it refused
    assert not marker.exists()


def test_evaluate_cli_refuses_a_hostile_checkpoint_in_one_line(tmp_path: Path) -> None:
    from corruptkit.cli.main import main

    marker = tmp_path / "marker"
    _hostile(tmp_path / "run", marker, legacy=False)
    res = CliRunner().invoke(main, ["evaluate", str(tmp_path / "run"), "--out", str(tmp_path / "eval"), "--quiet"])
    assert res.exit_code == 1
    assert not marker.exists()
    err = res.output.strip()
    assert err.startswith("Error: ") and "weights_only=True" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "content",
    [b"", b"not a checkpoint at all", None],
    ids=["empty", "garbage", "truncated"],
)
def test_malformed_checkpoint_is_one_line(tmp_path: Path, content: bytes | None) -> None:
    run = tmp_path / "run"
    run.mkdir()
    if content is None:  # a real torch file cut in half
        torch.save({"format": 1, "model": {"w": torch.zeros(1000)}}, run / CHECKPOINT)
        data = (run / CHECKPOINT).read_bytes()
        content = data[: len(data) // 2]
    (run / CHECKPOINT).write_bytes(content)
    with pytest.raises(ValueError, match=r"checkpoint\.pt: not a loadable corruptkit checkpoint") as info:
        load_checkpoint(run)
    assert "\n" not in str(info.value)


def test_safe_but_foreign_file_is_refused(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    torch.save({"weights": torch.ones(3)}, run / CHECKPOINT)  # loadable, but no corruptkit keys
    with pytest.raises(ValueError, match="not a corruptkit checkpoint"):
        load_checkpoint(run)


def test_a_real_checkpoint_round_trips_under_weights_only(tmp_path: Path) -> None:
    import numpy as np

    model = torch.nn.Linear(3, 2)
    opt = make_optimizer(model.parameters(), "perception")
    sched = make_scheduler(opt, 10)
    model(torch.ones(1, 3)).sum().backward()
    opt.step()
    sched.step()
    g = torch_generator(7)
    torch.rand(3, generator=g)
    rng = np.random.default_rng(3)
    rng.random()
    save_checkpoint(
        tmp_path, model=model, optimizer=opt, scheduler=sched, generators={"order": g}, np_rngs={"aug": rng},
        epoch=2, step=5, settings={"stage": "perception", "seed": 0}, extra={"normalisers": {"seg_rgb": 0.5}},
    )
    state = load_checkpoint(tmp_path)
    assert state["epoch"] == 2 and state["step"] == 5
    assert torch.equal(state["model"]["weight"], model.weight.detach())
    assert state["np_rngs"]["aug"] == rng.bit_generator.state
    assert torch.equal(state["generators"]["order"], g.get_state())
    sched2 = make_scheduler(make_optimizer(torch.nn.Linear(3, 2).parameters(), "perception"), 10)
    sched2.load_state_dict(state["scheduler"])
    assert sched2.last_epoch == sched.last_epoch
