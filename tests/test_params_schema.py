"""Declared params schemas, driven by the registry (STYLE.md rule 13, issue 13 item 5).

- every mode declares a ``params_schema`` (corruptkit.params);
- every params ``corrupt`` draws (several seeds and targets, every input form) passes its own schema;
- a deterministic tamper fuzzer over every mode (wrong types, NaN/inf, out of range, 20,000-item
  lists, missing and extra keys, nested records, bad JSON) gets only TypeError/ValueError whose
  message names ``params['key']`` (or the nested path), never a crash deep in numpy, never "a mode
  bug", each in bounded time;
- params at the edges of their schema (every bound, every list at its cap) replay in bounded time
  and memory, or are refused the same way.
"""

from __future__ import annotations

import json
import math
import time
import tracemalloc
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.errors import SeverityError
from corruptkit.params import Choice, Field, Flag, Int, Num, Opt, Records, Seq, check_params

from _frames import camera_frame, lidar_bev, point_cloud

MODES = list(ck.modes())
#: The longest list any params may hold: caps keep what a kernel allocates near the input's size.
MAX_LIST_CAP = 4096
#: A replay, refused or not, on the small test inputs (seconds; generous for a loaded 2-core box).
CALL_LIMIT_S = 5.0


def _inputs(mode: str) -> list[tuple[str, np.ndarray]]:
    spec = ck.get_mode(mode).spec
    if spec.modality == "camera":
        return [("image", camera_frame(3, 72, 160))]
    out = [("bev", lidar_bev(3))]
    if "points" in spec.inputs:
        out.append(("points", point_cloud(3, 3000)))
    return out


def _schema(mode: str) -> Mapping[str, Field]:
    schema = ck.get_mode(mode).params_schema
    assert schema is not None, f"{mode} declares no params_schema"
    return schema


# --- every mode declares one, and what it draws passes it ---


@pytest.mark.parametrize("mode", MODES)
def test_every_mode_declares_a_params_schema(mode):
    schema = ck.get_mode(mode).params_schema
    assert isinstance(schema, Mapping) and schema, f"{mode} must declare params_schema (corruptkit.params)"
    assert "mode" not in schema
    for key, spec in schema.items():
        assert isinstance(key, str) and isinstance(spec, Field), (mode, key)
    for path, spec in _walk(schema):
        if isinstance(spec, (Seq, Records)):
            assert spec.max_len <= MAX_LIST_CAP, f"{mode} {path}: a list cap of {spec.max_len} lets params allocate without bound"


def _targets(mode: str) -> list[float | None]:
    spec = ck.get_mode(mode).spec
    return [None, spec.train_K[0], spec.train_K[1], spec.eval_K]


@pytest.mark.parametrize("mode", MODES)
def test_drawn_params_pass_their_schema(mode):
    schema = _schema(mode)
    checked = 0
    for _form, x in _inputs(mode):
        for K in _targets(mode):
            for seed in (0, 1, 2):
                try:
                    r = ck.corrupt(x, mode, K=K, seed=seed)
                except SeverityError:
                    continue  # beyond what this small frame can reach
                check_params(r.params, schema)
                checked += 1
    assert checked >= 3, f"{mode}: only {checked} draws reached their target"


# --- the tamper fuzzer ---


def _walk(schema: Mapping[str, Field], where: str = "params") -> Iterator[tuple[str, Field]]:
    for key, spec in schema.items():
        path = f"{where}[{key!r}]"
        yield path, spec
        inner = spec.inner if isinstance(spec, Opt) else spec
        if isinstance(inner, Records):
            yield from _walk(inner.fields, f"{path}[0]")
        elif isinstance(inner, Seq):
            yield f"{path}[0]", inner.item


def _bad_values(spec: Field, value: Any) -> Iterator[tuple[str, Any]]:
    """(what, value) pairs that ``spec`` must refuse; ``value`` is the valid value they replace."""
    if isinstance(spec, Opt):
        for what, v in _bad_values(spec.inner, value if value is not None else _example(spec.inner)):
            if v is not None:
                yield what, v
        return
    common = [("a string", "1"), ("a dict", {"x": 1}), ("a nested deep list", _deep_list(500))]
    if not isinstance(spec, Flag):
        common.append(("true", True))
    if not isinstance(spec, Opt):
        common.append(("null", None))
    yield from common
    if isinstance(spec, Num):
        yield from [("NaN", math.nan), ("inf", math.inf), ("-inf", -math.inf), ("10**400", 10**400), ("a list", [1.0])]
        if math.isfinite(spec.lo):
            yield "below the range", spec.lo - max(1.0, abs(spec.lo))
        if math.isfinite(spec.hi):
            yield "above the range", spec.hi + max(1.0, abs(spec.hi))
    elif isinstance(spec, Int):
        yield from [("a float", 1.5), ("an integral float", float(spec.lo)), ("NaN", math.nan), ("2**200", 2**200)]
        yield "below the range", spec.lo - 1
        yield "above the range", spec.hi + 1
    elif isinstance(spec, Choice):
        yield from [("an int", 3), ("an unknown option", "no-such-option"), ("empty", "")]
    elif isinstance(spec, Flag):
        yield from [("1", 1), ("0", 0), ("'true'", "true")]
    elif isinstance(spec, (Seq, Records)):
        first = value[0] if value else _example(spec.item if isinstance(spec, Seq) else spec)
        yield "20,000 items", [first] * 20_000
        yield "a scalar", 1.0
        if spec.min_len > 0:
            yield "empty", []
        if spec.max_len < MAX_LIST_CAP:
            yield "one item over the cap", [first] * (spec.max_len + 1)


def _deep_list(depth: int) -> Any:
    v: Any = 1.0
    for _ in range(depth):
        v = [v]
    return v


def _example(spec: Field) -> Any:
    if isinstance(spec, Num):
        return float(min(max(0.0, spec.lo), spec.hi))
    if isinstance(spec, Int):
        return max(0, spec.lo)
    if isinstance(spec, Choice):
        return spec.options[0]
    if isinstance(spec, Flag):
        return False
    if isinstance(spec, Opt):
        return None
    if isinstance(spec, Seq):
        return [_example(spec.item)] * spec.min_len
    if isinstance(spec, Records):
        return {k: _example(f) for k, f in spec.fields.items()}
    raise AssertionError(spec)


def _tamperings(params: dict[str, Any], schema: Mapping[str, Field]) -> Iterator[tuple[str, str, Any]]:
    """(description, path the error must name, tampered params)."""
    for key, spec in schema.items():
        path = f"params[{key!r}]"
        for what, v in _bad_values(spec, params[key]):
            yield f"{path} {what}", path, {**params, key: v}
        rest = {k: v for k, v in params.items() if k != key}
        yield f"{path} missing", path, rest
        inner = spec.inner if isinstance(spec, Opt) else spec
        value = params[key]
        if isinstance(inner, Records) and value:
            rec = value[0]
            yield f"{path}[0] not a dict", f"{path}[0]", {**params, key: ["x", *value[1:]]}
            yield f"{path}[0] extra key", f"{path}[0]", {**params, key: [{**rec, "zzz": 1.0}, *value[1:]]}
            for field_name, field_spec in inner.fields.items():
                sub = f"{path}[0][{field_name!r}]"
                drop = {k: v for k, v in rec.items() if k != field_name}
                yield f"{sub} missing", sub, {**params, key: [drop, *value[1:]]}
                for what, v in _bad_values(field_spec, rec[field_name]):
                    yield f"{sub} {what}", sub, {**params, key: [{**rec, field_name: v}, *value[1:]]}
        elif isinstance(inner, Seq) and value:
            sub = f"{path}[0]"
            for what, v in _bad_values(inner.item, value[0]):
                yield f"{sub} {what}", sub, {**params, key: [v, *value[1:]]}
    yield "an extra key", "params", {**params, "zzz_unknown": 1.0}
    yield "mode not a string", "params['mode']", {**params, "mode": 5}
    yield "unknown mode", "params['mode']", {**params, "mode": "camera/no_such_mode"}


def _fails_well(call, path: str, what: str) -> None:
    t0 = time.perf_counter()
    try:
        call()
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        assert "\n" not in msg, f"{what}: a multi-line message: {msg!r}"
        assert path in msg, f"{what}: the message does not name {path}: {type(exc).__name__}: {msg}"
        assert "mode bug" not in msg and "not plain JSON data" not in msg or path in msg, msg
    except Exception as exc:  # noqa: BLE001 - any other exception is the defect under test
        raise AssertionError(f"{what}: {type(exc).__name__} instead of TypeError/ValueError: {exc}") from exc
    else:
        raise AssertionError(f"{what}: accepted")
    finally:
        elapsed = time.perf_counter() - t0
    assert elapsed < CALL_LIMIT_S, f"{what}: took {elapsed:.1f} s"


@pytest.mark.parametrize("mode", MODES)
def test_tampered_params_fail_naming_the_param(mode):
    schema = _schema(mode)
    for form, x in _inputs(mode):
        params = ck.corrupt(x, mode, seed=0).params
        n = 0
        for what, path, tampered in _tamperings(params, schema):
            _fails_well(lambda t=tampered, x=x: ck.replay(x, t), path, f"{mode} on {form}: {what}")
            n += 1
        assert n >= 10


@pytest.mark.parametrize("mode", MODES)
def test_tampered_json_strings_fail_naming_the_param(mode):
    form, x = _inputs(mode)[0]
    params = ck.corrupt(x, mode, seed=0).params
    key = next(k for k, s in _schema(mode).items() if isinstance(s, Num) or (isinstance(s, Opt) and isinstance(s.inner, Num)))
    text = json.dumps(params)
    for bad, label in ((math.nan, "NaN"), (math.inf, "Infinity"), (-math.inf, "-Infinity")):
        tampered = json.dumps({**params, key: bad})  # json writes NaN / Infinity, which json.loads reads back
        assert label in tampered
        _fails_well(lambda t=tampered: ck.replay(x, t), f"params[{key!r}]", f"{mode}: {label} in the JSON")
    _fails_well(lambda: ck.replay(x, text[:-5]), "params", f"{mode}: truncated JSON")
    _fails_well(lambda: ck.replay(x, "[" * 100_000 + "]" * 100_000), "params", f"{mode}: deeply nested JSON")
    _fails_well(lambda: ck.replay(x, json.dumps([params])), "params", f"{mode}: a JSON list")


def test_nan_in_params_of_a_mode_without_schema_is_a_value_error_naming_it(monkeypatch):
    """normalise_params on replay: NaN/inf in user params is the caller's error, never "a mode bug"."""
    cls = ck.get_mode("camera/ghosting")
    x = camera_frame(0, 48, 64)
    params = ck.corrupt(x, "camera/ghosting", seed=0).params
    monkeypatch.setattr(cls, "params_schema", None)
    first = next(iter(params["ghosts"][0])) if params.get("ghosts") else None
    tampered = json.loads(json.dumps(params))
    if first is not None:
        tampered["ghosts"][0][first] = math.nan
        path = f"params['ghosts'][0][{first!r}]"
    else:
        tampered["variant"] = math.inf
        path = "params['variant']"
    with pytest.raises(ValueError) as err:
        ck.replay(x, tampered)
    assert path in str(err.value) and "mode bug" not in str(err.value)


# --- the edges of each schema: bounded time and memory ---


def _edge_values(spec: Field, value: Any) -> Iterator[tuple[str, Any]]:
    inner = spec.inner if isinstance(spec, Opt) else spec
    if isinstance(inner, Num):
        for bound in (inner.lo, inner.hi):
            if math.isfinite(bound):
                yield f"= {bound:g}", float(bound)
    elif isinstance(inner, Int):
        yield f"= {inner.lo}", inner.lo
        yield f"= {inner.hi}", inner.hi
    elif isinstance(inner, (Seq, Records)) and value:
        yield f"{inner.max_len} items (the cap)", [value[0]] * inner.max_len
        yield f"{inner.min_len} items (the floor)", value[: inner.min_len]
        if isinstance(inner, Records):
            for name, f in inner.fields.items():
                for what, v in _edge_values(f, value[0][name]):
                    yield f"[*][{name!r}] {what}", [{**rec, name: v} for rec in value]
        else:
            for what, v in _edge_values(inner.item, value[0]):
                yield f"[*] {what}", [v for _ in value]


@pytest.mark.parametrize("mode", MODES)
def test_params_at_the_edges_of_the_schema_replay_in_bounded_time_and_memory(mode):
    schema = _schema(mode)
    for form, x in _inputs(mode):
        params = ck.corrupt(x, mode, seed=1).params
        budget = 64 * x.nbytes + 64 * 2**20  # numpy allocations, traced
        for key, spec in schema.items():
            for what, v in _edge_values(spec, params[key]):
                label = f"{mode} on {form}: params[{key!r}] {what}"
                tracemalloc.start()
                t0 = time.perf_counter()
                try:
                    r = ck.replay(x, {**params, key: v})
                except (TypeError, ValueError) as exc:
                    assert f"params[{key!r}]" in str(exc), f"{label}: {exc}"
                    continue
                except Exception as exc:  # noqa: BLE001
                    raise AssertionError(f"{label}: {type(exc).__name__}: {exc}") from exc
                finally:
                    elapsed = time.perf_counter() - t0
                    peak = tracemalloc.get_traced_memory()[1]
                    tracemalloc.stop()
                assert elapsed < CALL_LIMIT_S, f"{label}: {elapsed:.1f} s"
                assert peak < budget, f"{label}: {peak / 2**20:.0f} MiB for a {x.nbytes / 2**20:.2f} MiB input"
                assert r.mask.dtype == np.float32 and 0.0 <= float(r.mask.min()) and float(r.mask.max()) <= 1.0, label
                assert np.isfinite(r.data).all(), label


# --- the held-out protocol's generic schemes go through the same checks ---


@pytest.mark.parametrize("scheme", ["generic/uniform_mask", "generic/elliptical_occlusion"])
@pytest.mark.parametrize("modality", ["camera", "lidar"])
def test_tampered_generic_scheme_params_fail_naming_the_param(scheme, modality):
    from corruptkit import protocol

    x = camera_frame(3, 72, 160) if modality == "camera" else lidar_bev(3)
    fn = protocol.uniform_mask if scheme == "generic/uniform_mask" else protocol.elliptical_occlusion
    r = fn(x, modality, 30.0, seed=2)
    schema = protocol.GENERIC_SCHEMAS[scheme]
    check_params(r.params, schema)
    assert protocol.replay(x, json.dumps(r.params)).mask.tobytes() == r.mask.tobytes()
    n = 0
    for what, path, tampered in _tamperings(r.params, schema):
        if what.startswith("unknown mode") or what.startswith("mode not"):
            continue  # dispatch by name: an unknown name is a registry mode's error (tested above)
        _fails_well(lambda t=tampered: protocol.replay(x, t), path, f"{scheme} on {modality}: {what}")
        n += 1
    assert n >= 10
    _fails_well(lambda: protocol.replay(x, json.dumps(r.params)[:-3]), "params", f"{scheme}: truncated JSON")
