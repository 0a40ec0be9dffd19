"""Small-scale replication of the VG-SAF paper's claims on corruptkit's own data, with intervals.

    .venv/bin/python benchmarks/replicate.py --out DIR [--preset smoke|default|long|paper-epochs]
        [--seeds N] [--workers 2] [--threads 1] [--device cpu|cuda] [--samples N] [...]

For each of N training seeds: the tiny config's camera and LiDAR experts (Stage 1, the perception
curriculum mapped onto the preset's epochs), then four fusion stages on those same frozen experts,
one per attention setting (none, local, trust, full), then the held-out evaluation (Table II, the
generic-mask sweeps, the paper's shared-model L1 ablation, the per-setting L1 ablation, and the
head-level mask-weighted variance ratios). Beside them, 1-seed side runs: the LiDAR expert under the
paper's literal heatmap supervision (and under its fully literal heatmap loss) for the departures
table, short LiDAR runs with the relative and the anchored L_cal target at lambda_cal x1 and x10,
and a diagnosis of the camera variance at K = 100 % under the generic masks.

Tasks run in ``--workers`` processes (spawned, ``--threads`` torch threads each; on a shared or
2-core CPU, 2 x 1 beats 1 x 2 because the small convolutions do not scale across threads). Every
finished task is stored under ``DIR/tasks/``; a rerun with the same ``--out`` skips them, so an
interrupted run continues. ``--report-only`` rebuilds the report from the stored tasks (a run cut
short reports the seeds that finished). Writes ``DIR/replication.json`` (claims with intervals and
verdicts, per-mode tables, departures, side runs, times), ``DIR/report.md``, the plots of seed 0's
evaluation and ``DIR/per_frame.json.gz`` (the per-frame values behind every interval).

The statistics are in ``benchmarks/replication_stats.py``, the Markdown in
``benchmarks/replication_report.py``.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import platform
import shutil
import sys
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import replication_report  # noqa: E402
import replication_stats as stats  # noqa: E402

#: The paper's Table II ratios Vbar / Vbar_clean (36 Longest6 routes, 3 runs, the paper config).
PAPER_V_RATIO = {
    "camera/signal_drop": 37.5, "camera/local_noise": 5.8, "camera/local_exposure_pulse": 22.8,
    "camera/local_occlusion": 11.8, "camera/night_lowlight": 7.1, "camera/motion_blur": 29.1,
    "camera/ghosting": 3.6, "camera/color_shift": 1.1, "lidar/signal_drop": 57.9,
    "lidar/range_dropout": 6.2, "lidar/frustum_occlusion": 37.7, "lidar/local_speckle": 3.2,
    "lidar/feature_noise": 5.7,
}
SETTINGS = ("none", "local", "trust", "full")

#: Sizes per preset. ``default`` is sized to about 25 minutes of an idle 2-core machine with 2
#: workers x 1 thread (measured as CPU seconds per task, see replication.json's ``times``), under the
#: 40-minute budget with margin; ``long`` and ``paper-epochs`` are for longer budgets or a GPU.
PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {"samples": 4, "val_samples": 2, "perception_epochs": 2, "fusion_epochs": 2, "batch_size": 2, "routes": 1, "frames": 2,
              "seeds": 2, "side_samples": 2, "side_epochs": 2, "side_routes": 1, "diag_routes": 1, "K_grid": (0, 50, 100), "bootstrap": 50},
    "default": {"samples": 128, "val_samples": 16, "perception_epochs": 32, "fusion_epochs": 20, "batch_size": 8, "routes": 12, "frames": 4,
                "seeds": 3, "side_samples": 64, "side_epochs": 16, "side_routes": 4, "diag_routes": 6,
                "K_grid": (0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100), "bootstrap": 1000},
    "long": {"samples": 160, "val_samples": 16, "perception_epochs": 40, "fusion_epochs": 24, "batch_size": 8, "routes": 16, "frames": 4,
             "seeds": 5, "side_samples": 128, "side_epochs": 32, "side_routes": 8, "diag_routes": 8,
             "K_grid": (0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100), "bootstrap": 2000},
    "paper-epochs": {"samples": 256, "val_samples": 32, "perception_epochs": 140, "fusion_epochs": 100, "batch_size": 8, "routes": 36, "frames": 4,
                     "seeds": 3, "side_samples": 256, "side_epochs": 70, "side_routes": 12, "diag_routes": 12,
                     "K_grid": (0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100), "bootstrap": 2000},
}
SIZE_KEYS = ("samples", "val_samples", "perception_epochs", "fusion_epochs", "batch_size", "routes", "frames", "seeds",
             "side_samples", "side_epochs", "side_routes", "diag_routes", "bootstrap")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output folder (tasks already in DIR/tasks are reused)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="default", help="sizes (default: default, ~25 min idle on 2 cores)")
    for key in SIZE_KEYS:
        p.add_argument(f"--{key.replace('_', '-')}", type=int, default=None, help=f"override the preset's {key}")
    p.add_argument("--workers", type=int, default=2, help="task processes (1: in this process)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    p.add_argument("--device", default="cpu", help="torch device of training and evaluation: cpu or cuda (needs a CUDA build and GPU)")
    p.add_argument("--supervision-variance", choices=("none", "literal"), default="none",
                   help="heatmap logits' supervision of the main runs (default none: the labelled departure; literal = the paper's focal / V)")
    p.add_argument("--heatmap-het-reduction", choices=("mean", "num_pos"), default="mean", help="heatmap L_het reduction of the main runs (default mean)")
    p.add_argument("--no-side-runs", action="store_true", help="skip the literal, anchored and camera-diagnosis side runs")
    p.add_argument("--skip", action="append", default=[], metavar="TASK_ID", help="leave this task (and what depends on it) out of the plan; repeatable")
    p.add_argument("--report-only", action="store_true", help="rebuild replication.json and report.md from DIR/tasks")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    args = p.parse_args(argv)
    preset = PRESETS[args.preset]
    for key in (*SIZE_KEYS, "K_grid"):
        if getattr(args, key, None) is None:
            setattr(args, key, preset[key])
    if args.device not in ("cpu", "cuda") and not args.device.startswith("cuda:"):
        p.error(f"--device must be cpu or cuda[:N]; got {args.device!r}")
    return args


# ----------------------------------------------------------------------------- tasks
@dataclass
class Task:
    """One unit of work: ``kind`` with plain ``params``, run after ``deps``; lower ``priority`` first."""

    id: str
    kind: str
    params: dict[str, Any]
    deps: tuple[str, ...] = ()
    priority: int = 0
    result: dict[str, Any] | None = field(default=None, repr=False)


def plan(args: argparse.Namespace, out: Path) -> list[Task]:
    """Every task of the run. Seeds are ordered so that a run cut short has whole seeds finished."""
    runs = out / "runs"
    common = {"samples": args.samples, "val_samples": args.val_samples, "batch_size": args.batch_size, "device": args.device}
    ev = {"routes": args.routes, "frames": args.frames, "K_grid": list(args.K_grid), "batch_size": args.batch_size}
    main_loss = {"supervision_variance": args.supervision_variance, "heatmap_het_reduction": args.heatmap_het_reduction}
    tasks: list[Task] = []
    for i, seed in enumerate(range(args.seeds)):
        base = 100 * i
        cam, lid = f"expert-camera-s{seed}", f"expert-lidar-s{seed}"
        tasks.append(Task(cam, "expert", {"modality": "camera", "seed": seed, "run": str(runs / f"s{seed}" / "camera"), "epochs": args.perception_epochs, **common}, priority=base))
        tasks.append(Task(lid, "expert", {"modality": "lidar", "seed": seed, "run": str(runs / f"s{seed}" / "lidar"), "epochs": args.perception_epochs, **common, **main_loss}, priority=base + 1))
        fusions = {}
        for j, setting in enumerate(SETTINGS):
            fid = f"fusion-{setting}-s{seed}"
            fusions[setting] = str(runs / f"s{seed}" / f"fusion_{setting}")
            tasks.append(Task(fid, "fusion", {"seed": seed, "attention": setting, "experts": [str(runs / f"s{seed}" / "camera"), str(runs / f"s{seed}" / "lidar")],
                                              "run": fusions[setting], "epochs": args.fusion_epochs, **common}, deps=(cam, lid), priority=base + 2 + j))
        tasks.append(Task(f"eval-s{seed}", "eval", {"seed": seed, "fusions": fusions, "eval_dir": str(out / "eval" / f"s{seed}"), **ev},
                          deps=tuple(f"fusion-{s}-s{seed}" for s in SETTINGS), priority=base + 6))
    if not args.no_side_runs:
        s0 = runs / "s0"
        for j, (name, loss) in enumerate((("literal-supervision", {"supervision_variance": "literal", "heatmap_het_reduction": args.heatmap_het_reduction}),
                                          ("literal-all", {"supervision_variance": "literal", "heatmap_het_reduction": "num_pos"}))):
            if loss == main_loss:
                continue
            tid = f"expert-lidar-{name}"
            tasks.append(Task(tid, "expert", {"modality": "lidar", "seed": 0, "run": str(runs / "side" / f"lidar_{name}"), "epochs": args.perception_epochs, **common, **loss}, priority=10 + j))
            tasks.append(Task(f"table-{name}", "lidar_table", {"lidar_run": str(runs / "side" / f"lidar_{name}"), "fusion_run": str(s0 / "fusion_full"),
                                                               "samples": args.samples, "val_samples": args.val_samples, **ev},
                              deps=(tid, "fusion-full-s0"), priority=12 + j))
        tasks.append(Task("camera-diag", "camera_diag", {"fusion_run": str(s0 / "fusion_full"), "routes": args.diag_routes, "frames": args.frames,
                                                         "batch_size": args.batch_size}, deps=("fusion-full-s0",), priority=14))
        for j, (target, scale) in enumerate((("relative", 1.0), ("relative", 10.0), ("anchored", 1.0), ("anchored", 10.0))):
            tasks.append(Task(f"calib-{target}-x{scale:g}", "calibration", {"cal_target": target, "lambda_cal_scale": scale, "run": str(runs / "side" / f"calib_{target}_x{scale:g}"),
                                                                       "epochs": args.side_epochs, "routes": args.side_routes, "frames": 2, **common,
                                                                       "samples": args.side_samples, **main_loss}, priority=150 + j))
    return tasks


_CACHE: dict[tuple[Any, ...], Any] = {}


def _init_worker(threads: int) -> None:
    # import the whole stack once, at the start, so a long run uses one version of the code even
    # if the tree changes while it runs
    import torch

    import corruptkit as ck
    import corruptkit.protocol  # noqa: F401
    import corruptkit.torch.evaluate.suite  # noqa: F401
    import corruptkit.torch.train  # noqa: F401
    import replication_tasks  # noqa: F401

    ck.modes()
    torch.set_num_threads(threads)


def _train_scenes(n: int, val: int) -> tuple[Any, Any]:
    from corruptkit.torch.config import configs
    from corruptkit.torch.train import scene_seeds
    from corruptkit.torch.train.data import SceneSet

    key = ("train", n, val)
    if key not in _CACHE:
        scenes, v = SceneSet(scene_seeds("train", n), configs["tiny"]), SceneSet(scene_seeds("val", val), configs["tiny"])
        scenes.warm()
        v.warm()
        _CACHE[key] = (scenes, v)
    return _CACHE[key]


def _eval_scenes(routes: int, frames: int) -> Any:
    from corruptkit.torch.config import configs
    from corruptkit.torch.evaluate.data import EvalScenes

    key = ("eval", routes, frames)
    if key not in _CACHE:
        _CACHE[key] = EvalScenes(routes, frames, configs["tiny"])
    return _CACHE[key]


def run_task(kind: str, params: dict[str, Any], progress: bool = False) -> dict[str, Any]:
    """Run one task in this process; returns its plain-data result with ``wall_s`` and ``cpu_s``."""
    import replication_tasks

    t0, c0 = time.perf_counter(), time.process_time()
    fn = getattr(replication_tasks, f"task_{kind}")
    result = fn(params, _train_scenes, _eval_scenes, progress)
    return {**result, "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "pid": os.getpid()}


def run_all(tasks: list[Task], out: Path, workers: int, threads: int, progress: bool) -> dict[str, dict[str, Any]]:
    """Run ``tasks`` respecting their dependencies; a task whose result file exists is reused."""
    store = out / "tasks"
    store.mkdir(parents=True, exist_ok=True)
    done: dict[str, dict[str, Any]] = {}
    for t in tasks:
        f = store / f"{t.id}.json"
        if f.exists():
            stored = json.loads(f.read_text())
            if stored.get("params") == json.loads(json.dumps(t.params)):
                done[t.id] = stored["result"]
    pending = {t.id: t for t in tasks if t.id not in done}
    log(f"{len(tasks)} tasks, {len(done)} already done, {len(pending)} to run on {workers} worker(s) x {threads} thread(s)")

    def finish(t: Task, result: dict[str, Any]) -> None:
        done[t.id] = result
        tmp = store / f".{t.id}.json.tmp"
        tmp.write_text(json.dumps({"id": t.id, "kind": t.kind, "params": t.params, "result": result}) + "\n")
        os.replace(tmp, store / f"{t.id}.json")
        log(f"done {t.id}: {result['wall_s']:.0f} s wall, {result['cpu_s']:.0f} s CPU ({len(done)}/{len(tasks)})")

    def ready() -> list[Task]:
        return sorted((t for t in pending.values() if all(d in done for d in t.deps)), key=lambda t: t.priority)

    if workers <= 1:
        _init_worker(threads)
        while pending:
            nxt = ready()
            if not nxt:
                raise RuntimeError(f"tasks with unmet dependencies: {sorted(pending)}")
            t = nxt[0]
            del pending[t.id]
            finish(t, run_task(t.kind, t.params, progress))
        return done
    running: dict[Future[dict[str, Any]], Task] = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_init_worker, initargs=(threads,)) as pool:
        while pending or running:
            for t in ready():
                if len(running) >= workers:
                    break
                del pending[t.id]
                running[pool.submit(run_task, t.kind, t.params, False)] = t
                log(f"start {t.id}")
            if not running:
                raise RuntimeError(f"tasks with unmet dependencies: {sorted(pending)}")
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                finish(running.pop(fut), fut.result())
    return done


# ----------------------------------------------------------------------------- aggregation
def aggregate(args: argparse.Namespace, tasks: list[Task], done: dict[str, dict[str, Any]], wall: float) -> tuple[dict[str, Any], dict[str, Any]]:
    """Claims with intervals over the seeds whose evaluation finished; returns (replication, per_frame)."""
    seeds = [s for s in range(args.seeds) if f"eval-s{s}" in done]
    if not seeds:
        raise RuntimeError("no seed finished its evaluation yet: nothing to report")
    evals = [done[f"eval-s{s}"] for s in seeds]
    boot = stats.Bootstrap(len(seeds), args.routes, args.frames, n=args.bootstrap, seed=0)
    K = evals[0]["K_grid"]
    i50 = K.index(50.0) if 50.0 in K else len(K) // 2
    pf = [e["per_frame"] for e in evals]
    claims = {
        "v_ratio_3x_in_10_of_13": stats.v_ratio_claim([p["modes"] for p in pf], boot, PAPER_V_RATIO),
        "attention_monotone": stats.attention_claim([p["sweep"] for p in pf], K, boot),
        "l1_ordering": stats.l1_claim({c: [e["l1_per_model"][c]["frames"][i50] for e in evals] for c in SETTINGS}, boot, "one fusion stage trained per setting"),
        "vwp_rises": stats.vwp_claim([p["sweep"]["both"]["V_wp"] for p in pf], K, boot),
    }
    shared_l1 = stats.l1_claim({c: [p["sweep"]["both"][f"l1_{c}"][i50] for p in pf] for c in SETTINGS}, boot, "the paper's protocol: one model (trained under full) evaluated under each setting")
    head = stats.head_ratio_summary([e["head"] for e in evals], boot)
    modes = []
    for row in evals[0]["modes"]:
        m = row["mode"]
        modes.append({
            "mode": m, "K": float(sum(e["modes_by_name"][m]["K"] for e in evals) / len(evals)),
            "v_ratio": claims["v_ratio_3x_in_10_of_13"]["modes"][m], "head": head[m], "paper": PAPER_V_RATIO[m],
            "delta_t": float(sum(e["modes_by_name"][m]["delta_t"] for e in evals) / len(evals)),
            "per_seed_v_ratio": [e["modes_by_name"][m]["v_ratio"] for e in evals],
        })
    l1_curves = {c: {"K": K, "median_per_model": _pooled_medians([e["l1_per_model"][c]["frames"] for e in evals]),
                     "median_shared": _pooled_medians([p["sweep"]["both"][f"l1_{c}"] for p in pf])} for c in SETTINGS}
    side = {t.id: done[t.id] for t in tasks if t.kind in ("lidar_table", "camera_diag", "calibration") and t.id in done}
    experts = {t.id: _expert_summary(done[t.id]) for t in tasks if t.kind in ("expert", "fusion") and t.id in done}
    times = {t.id: {"wall_s": done[t.id]["wall_s"], "cpu_s": done[t.id]["cpu_s"]} for t in tasks if t.id in done}
    cpu_total = sum(v["cpu_s"] for v in times.values())
    replication = {
        "preset": args.preset,
        "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()},
        "seeds_finished": seeds,
        "seeds_planned": args.seeds,
        "tasks_finished": len([t for t in tasks if t.id in done]),
        "tasks_planned": len(tasks),
        "claims": claims,
        "l1_shared_protocol": shared_l1,
        "modes": modes,
        "l1_curves": l1_curves,
        "paper_protocol_claims_per_seed": [e["claims"] for e in evals],
        "side_runs": side,
        "training": experts,
        "times": times,
        "wall_minutes": wall / 60.0,
        "cpu_minutes": cpu_total / 60.0,
        "idle_estimate_minutes": cpu_total / 60.0 / max(args.workers, 1),
        "machine": _machine(args),
        "paper_v_ratio": PAPER_V_RATIO,
    }
    per_frame = {"seeds": seeds, "routes": args.routes, "frames": args.frames, "K_grid": K,
                 "evals": [{"per_frame": e["per_frame"], "l1_per_model": {c: e["l1_per_model"][c]["frames"] for c in SETTINGS},
                            "head": [{"mode": r["mode"], **{n: r[n]["sums"] for n in r if n not in ("mode", "modality")}} for r in e["head"]]} for e in evals]}
    return replication, per_frame


def _pooled_medians(per_seed: list[list[list[float]]]) -> list[float]:
    import numpy as np

    return [float(np.median(np.concatenate([np.asarray(s[k]) for s in per_seed]))) for k in range(len(per_seed[0]))]


def _expert_summary(r: dict[str, Any]) -> dict[str, Any]:
    keep = ("steps", "normalisers", "last_epoch", "phases", "wall_s", "cpu_s", "cal_anchor")
    return {k: r[k] for k in keep if k in r}


def _machine(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"cpu_count": os.cpu_count(), "workers": args.workers, "threads_per_worker": args.threads, "device": args.device,
            "torch": torch.__version__, "python": platform.python_version(), "loadavg_at_end": load, "commit": _commit()}


def _commit() -> str | None:
    # the code the run used: REPLICATE_COMMIT when run from an exported snapshot, else the checkout's HEAD
    if os.environ.get("REPLICATE_COMMIT"):
        return os.environ["REPLICATE_COMMIT"]
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def _round(x: Any) -> Any:
    if isinstance(x, float):
        return float(f"{x:.6g}")
    if isinstance(x, list):
        return [_round(v) for v in x]
    if isinstance(x, dict):
        return {k: _round(v) for k, v in x.items()}
    return x


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise SystemExit(f"--device {args.device}: torch {torch.__version__} sees no CUDA device (a CPU build, or no GPU); run with --device cpu")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tasks = plan(args, out)
    if args.skip:
        unknown = set(args.skip) - {t.id for t in tasks}
        if unknown:
            raise SystemExit(f"--skip: no such task {sorted(unknown)}; the plan has {sorted(t.id for t in tasks)}")
        dropped = set(args.skip)
        while True:  # and everything that depends on a dropped task
            more = {t.id for t in tasks if t.id not in dropped and dropped & set(t.deps)}
            if not more:
                break
            dropped |= more
        tasks = [t for t in tasks if t.id not in dropped]
        log(f"skipping {sorted(dropped)}")
    if args.report_only:
        done = {t.id: json.loads((out / "tasks" / f"{t.id}.json").read_text())["result"] for t in tasks if (out / "tasks" / f"{t.id}.json").exists()}
    else:
        done = run_all(tasks, out, args.workers, args.threads, not args.quiet)
    wall = sum(d["wall_s"] for d in done.values()) if args.report_only else time.perf_counter() - t0
    stored_wall = out / "tasks" / "_wall.json"
    if not args.report_only:
        stored_wall.write_text(json.dumps({"wall_s": wall}) + "\n")
    elif stored_wall.exists():
        wall = json.loads(stored_wall.read_text())["wall_s"]
    replication, per_frame = aggregate(args, tasks, done, wall)
    (out / "replication.json").write_text(json.dumps(_round(replication), indent=1) + "\n", "utf-8")
    with gzip.open(out / "per_frame.json.gz", "wt", encoding="utf-8") as f:
        json.dump(_round(per_frame), f)
    seed0 = out / "eval" / f"s{replication['seeds_finished'][0]}"
    for name in ("modes", "attention", "l1", "vwp"):
        if (seed0 / f"{name}.png").exists():
            shutil.copyfile(seed0 / f"{name}.png", out / f"{name}.png")
    replication_report.write(out, replication)
    verdicts = {k: v["verdict"] for k, v in replication["claims"].items()}
    log(f"done in {wall / 60:.1f} min ({replication['cpu_minutes']:.1f} CPU min) -> {out / 'report.md'}; {verdicts}")
    return 0


def log(msg: str) -> None:
    print(f"[replicate {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
