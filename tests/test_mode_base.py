"""The typed mode base class and the catalog fields it reads: stable mode_ids, accepted inputs."""

from __future__ import annotations

import dataclasses

import importlib

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.catalog import INPUT_FORMS
from corruptkit.mode import Mode, input_form
from corruptkit.registry import register_mode

catalog_module = importlib.import_module("corruptkit.catalog")  # the module, not ck.catalog()

#: The stable identifiers of the catalog rows. A mode_id never changes and is never reused: a
#: renamed mode keeps its row's mode_id. Adding a mode adds a line here; nothing else edits it.
MODE_IDS = {
    "camera/signal_drop": "camera.signal_drop",
    "camera/local_noise": "camera.local_noise",
    "camera/local_exposure_pulse": "camera.local_exposure_pulse",
    "camera/local_occlusion": "camera.local_occlusion",
    "camera/night_lowlight": "camera.night_lowlight",
    "camera/motion_blur": "camera.motion_blur",
    "camera/ghosting": "camera.ghosting",
    "camera/color_shift": "camera.color_shift",
    "lidar/signal_drop": "lidar.signal_drop",
    "lidar/range_dropout": "lidar.range_dropout",
    "lidar/frustum_occlusion": "lidar.frustum_occlusion",
    "lidar/local_speckle": "lidar.local_speckle",
    "lidar/feature_noise": "lidar.feature_noise",
}
#: The paper's numbers: they enter random-stream keys, so they never change either.
PAPER_IDS = {q: i + 1 for i, q in enumerate(q for q in MODE_IDS if q.startswith("camera/"))}
PAPER_IDS |= {q: i + 1 for i, q in enumerate(q for q in MODE_IDS if q.startswith("lidar/"))}


def test_mode_ids_are_stable_and_unique():
    got = {s.qualified: s.mode_id for s in ck.catalog()}
    assert got == MODE_IDS
    assert {s.qualified: s.id for s in ck.catalog()} == PAPER_IDS


@pytest.mark.parametrize("qualified", list(MODE_IDS))
def test_registration_takes_everything_from_the_catalog(qualified):
    cls = ck.get_mode(qualified)
    row = catalog_module.spec(qualified)
    assert cls.spec is row and cls.qualified == qualified
    assert cls.mode_id == row.mode_id and cls.inputs == row.inputs
    assert set(row.inputs) <= set(INPUT_FORMS[row.modality]) and row.inputs
    assert callable(cls.sample) and callable(cls.apply)
    assert "inputs" in row.to_dict() and isinstance(row.to_dict()["inputs"], list)


@pytest.mark.parametrize("qualified", [q for q in MODE_IDS if q.startswith("lidar/")])
def test_the_catalog_inputs_are_what_the_mode_does(qualified):
    """A LiDAR mode listed with "points" corrupts a cloud; one without refuses it with a ValueError."""
    from _frames import point_cloud

    row = catalog_module.spec(qualified)
    assert "bev" in row.inputs
    pts = point_cloud(0, 3000)
    if "points" in row.inputs:
        r = ck.corrupt(pts, qualified, seed=0)
        assert r.data.ndim == 2 and r.data.shape[1] == 4
    else:
        with pytest.raises(ValueError):
            ck.corrupt(pts, qualified, seed=0)


def test_camera_modes_take_images_only():
    assert all(s.inputs == ("image",) for s in ck.catalog("camera"))


def test_input_form():
    assert input_form("camera", np.zeros((4, 4, 3), np.uint8)) == "image"
    assert input_form("lidar", np.zeros((2, 256, 256), np.float32)) == "bev"
    assert input_form("lidar", np.zeros((10, 4), np.float32)) == "points"


def test_base_accepts_reads_the_catalog_row():
    class Probe(Mode):  # a BEV-only row
        spec = dataclasses.replace(catalog_module.spec("lidar/feature_noise"), inputs=("bev",))

    assert Probe.accepts("bev") and not Probe.accepts("points") and not Probe.accepts("image")
    with pytest.raises(NotImplementedError):
        Mode.apply(np.zeros(1), {})


def test_a_declared_accepts_points_must_agree_with_the_catalog():
    class Wrong(Mode):
        accepts_points = False

    with pytest.raises(ValueError, match="contradicts catalog inputs"):
        register_mode("lidar/feature_noise")(Wrong)


def test_registering_twice_or_without_a_catalog_row_raises():
    with pytest.raises(ValueError, match="registered twice"):
        register_mode("camera/ghosting")(type("Again", (Mode,), {}))
    with pytest.raises(ValueError, match="no entry in catalog"):
        register_mode("camera/not_a_mode")(type("Nope", (Mode,), {}))
    with pytest.raises(TypeError, match="subclass of corruptkit.mode.Mode"):
        register_mode("camera/ghosting")(type("Plain", (), {}))


@pytest.mark.parametrize("qualified", list(MODE_IDS))
def test_every_mode_subclasses_the_base(qualified):
    cls = ck.get_mode(qualified)
    assert issubclass(cls, Mode)
    assert cls.accepts(cls.spec.inputs[0]) and not cls.accepts("no-such-form")
    assert "accepts_points" not in vars(cls), "the catalog's inputs say which forms a mode takes"


@pytest.mark.parametrize(
    "row, needle",
    [
        ({"name": "x"}, "needs mode_id"),
        ({"name": "x", "mode_id": "lidar.x"}, "needs mode_id"),
        ({"name": "x", "mode_id": "camera/x"}, "needs mode_id"),
    ],
)
def test_catalog_refuses_a_bad_mode_id(row, needle):
    with pytest.raises(ValueError, match=needle):
        catalog_module._mode_id("camera", row)


@pytest.mark.parametrize("inputs", [None, [], ["points"], ["image", "image"], "image"])
def test_catalog_refuses_bad_inputs(inputs):
    with pytest.raises(ValueError, match="needs inputs"):
        catalog_module._inputs("camera", {"name": "x", "inputs": inputs})
