"""Small-scale replication of the VG-SAF paper's mechanism on corruptkit's own data, on CPU.

    .venv/bin/python benchmarks/replicate.py --out benchmarks/results/replication [--samples N]
        [--perception-epochs E] [--fusion-epochs F] [--routes R] [--frames T] [--threads 2]
        [--heatmap-het-reduction mean|num_pos]

Trains the tiny config's camera and LiDAR experts (Stage 1, perception curriculum mapped onto E
epochs) and the fusion stage (Stage 2, fusion curriculum on F epochs) on N synthetic scenes of the
training pool, then runs the whole evaluation suite on R x T held-out scenes. The LiDAR heatmap's
heteroscedastic term is reduced as ``--heatmap-het-reduction`` says (default ``mean``; ``num_pos`` is
the paper's literal sum / af, see :func:`corruptkit.torch.losses.heatmap_het_loss`). Writes:

- ``DIR/replication.json``: ``v_ratio`` (mode -> Vbar / Vbar_clean, 13 entries), ``claims``
  (``v_ratio_3x_in_10_of_13``, ``attention_monotone``, ``l1_ordering``, ``vwp_rises``, computed
  from the measurements), ``wall_minutes``, the settings, per-stage times and final losses, and the
  raw curves;
- ``DIR/report.md`` with the tables and plots (``DIR/*.png``), next to the paper's Table II;
- ``DIR/head_calibration.json``: per mode and variance head, mean log(V_noisy / V_clean) inside and
  outside the damage at head resolution (what Table II's pooled ratio compresses);
- ``DIR/runs/`` the three run folders (checkpoints, metrics logs) and ``DIR/eval/`` the suite's files.

The defaults fit the issue's budget (at most 40 minutes on 2 cores; about 15 on an idle pair).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from corruptkit.torch.losses import DEFAULT_HEATMAP_HET_REDUCTION, HEATMAP_HET_REDUCTIONS

#: The paper's Table II ratios Vbar / Vbar_clean (36 Longest6 routes, 3 runs, the paper config).
PAPER_V_RATIO = {
    "camera/signal_drop": 37.5, "camera/local_noise": 5.8, "camera/local_exposure_pulse": 22.8,
    "camera/local_occlusion": 11.8, "camera/night_lowlight": 7.1, "camera/motion_blur": 29.1,
    "camera/ghosting": 3.6, "camera/color_shift": 1.1, "lidar/signal_drop": 57.9,
    "lidar/range_dropout": 6.2, "lidar/frustum_occlusion": 37.7, "lidar/local_speckle": 3.2,
    "lidar/feature_noise": 5.7,
}
CLAIM_TEXT = {
    "v_ratio_3x_in_10_of_13": "Vbar / Vbar_clean >= 3x for at least 10 of the 13 modes",
    "attention_monotone": "with one modality corrupted, its mean attention falls monotonically with K while the other's rises",
    "l1_ordering": "at K = 50 % with both corrupted, median L1 full <= trust <= local <= none",
    "vwp_rises": "V_wp rises with K (both corrupted, up to K = 100 %)",
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--samples", type=int, default=160, help="training scenes (default 160)")
    p.add_argument("--val-samples", type=int, default=16, help="clean validation scenes for the normalisers")
    p.add_argument("--perception-epochs", type=int, default=40, help="epochs per expert (default 40; paper: 140)")
    p.add_argument("--fusion-epochs", type=int, default=24, help="fusion epochs (default 24; paper: 100)")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--routes", type=int, default=12, help="held-out routes")
    p.add_argument("--frames", type=int, default=4, help="frames per held-out route")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument(
        "--heatmap-het-reduction", choices=HEATMAP_HET_REDUCTIONS, default=DEFAULT_HEATMAP_HET_REDUCTION,
        help=f"reduction of the LiDAR heatmap's L_het (default {DEFAULT_HEATMAP_HET_REDUCTION}; num_pos = the paper's literal sum / af)",
    )
    p.add_argument("--diagnose-only", action="store_true", help="only (re)write DIR/head_calibration.json from the experts in DIR/runs")
    return p.parse_args(argv)


def head_calibration(runs: Path, scenes: Any, seed: int = 0, modalities: tuple[str, ...] = ("camera", "lidar")) -> dict[str, Any]:
    """Head-level calibration of the experts in ``runs/<modality>``: per mode, the mean of
    log(V_noisy / V_clean) over head cells inside the damage (M > 0.5 at head resolution) and outside
    it (M < 0.05), at the middle of the mode's training range, for every variance head. Explains
    Table II's pooled ratios: each head also gets ``pooled_clean`` / ``pooled_noisy``, the mean over
    the fusion grid of the worst-case pool of V / n (its normaliser), and each mode ``Vbar`` with the
    same for the sum of the two normalised heads (the fusion stage's Vbar)."""
    import numpy as np
    import torch

    import corruptkit as ck
    from corruptkit.torch.losses import resize_mask
    from corruptkit.torch.config import configs
    from corruptkit.torch.model import VGSAF, pool_variance
    from corruptkit.torch.train.perception import EXPERT_NORMALISERS
    from corruptkit.torch.train.state import load_checkpoint

    heads = {"camera": ("V_seg", "V_dep"), "lidar": ("V_bev", "V_det")}
    out: dict[str, Any] = {}
    for modality in modalities:
        names = heads[modality]
        expert = getattr(VGSAF("tiny"), modality)
        state = load_checkpoint(runs / modality)
        expert.load_state_dict(state["model"])
        expert.eval()
        norms = [state["extra"]["normalisers"][k] for k in EXPERT_NORMALISERS[modality]]
        grid = configs["tiny"].rgb_grid if modality == "camera" else configs["tiny"].bev_grid

        def pooled(v: Any) -> float:
            return float(pool_variance(v, grid).mean())
        key = "image" if modality == "camera" else "bev"

        def tensor(a: Any) -> Any:
            t = torch.from_numpy(np.ascontiguousarray(a))
            return (t.permute(2, 0, 1)[None].float() / 255.0).contiguous() if modality == "camera" else t[None]

        for spec in ck.catalog(modality):
            acc: dict[str, dict[str, list[float]]] = {
                n: {"inside": [], "outside": [], "pooled_clean": [], "pooled_noisy": []} for n in ("Vbar", *names)
            }
            for i in range(len(scenes)):
                x = scenes[i][key]
                r = ck.corrupt(x, spec.qualified, K=sum(spec.train_K) / 2, seed=seed + i)
                with torch.no_grad():
                    clean, noisy = expert(tensor(x)), expert(tensor(r.data))
                M = resize_mask(torch.from_numpy(r.mask)[None], tuple(getattr(clean, names[0]).shape[-2:]))[0]
                for n, norm in zip(names, norms, strict=True):
                    log_ratio = (getattr(noisy, n)[0] / getattr(clean, n)[0]).log()
                    for where, sel in (("inside", M > 0.5), ("outside", M < 0.05)):
                        if bool(sel.any()):
                            acc[n][where].append(float(log_ratio[sel].mean()))
                    acc[n]["pooled_clean"].append(pooled(getattr(clean, n) / norm))
                    acc[n]["pooled_noisy"].append(pooled(getattr(noisy, n) / norm))
                for branch, o in (("pooled_clean", clean), ("pooled_noisy", noisy)):
                    acc["Vbar"][branch].append(pooled(sum(getattr(o, n) / norm for n, norm in zip(names, norms, strict=True))))
            out[spec.qualified] = {
                n: {w: (float(np.mean(v)) if v else None) for w, v in acc[n].items() if n != "Vbar" or w.startswith("pooled")}
                for n in ("Vbar", *names)
            }
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import torch

    from corruptkit.torch.config import configs
    from corruptkit.torch.evaluate.data import EvalScenes
    from corruptkit.torch.evaluate import EvalSettings, evaluate
    from corruptkit.torch.train import TrainSettings, scene_seeds, train
    from corruptkit.torch.train.data import SceneSet

    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    out = Path(args.out)
    runs = out / "runs"
    if args.diagnose_only:
        diag = head_calibration(runs, SceneSet(scene_seeds("val", 4), configs["tiny"]), args.seed)
        (out / "head_calibration.json").write_text(json.dumps(diag, indent=2) + "\n", "utf-8")
        log(f"head calibration of {runs} -> {out / 'head_calibration.json'}")
        return 0
    runs.mkdir(parents=True, exist_ok=True)
    cfg = configs["tiny"]
    progress = not args.quiet
    times: dict[str, float] = {}

    t = time.perf_counter()
    scenes = SceneSet(scene_seeds("train", args.samples), cfg)
    val = SceneSet(scene_seeds("val", args.val_samples), cfg)
    scenes.warm()
    val.warm()
    times["render_train_val"] = time.perf_counter() - t
    log(f"rendered {len(scenes)} training and {len(val)} validation scenes in {times['render_train_val']:.0f}s")

    stages: dict[str, Any] = {}
    common = {"samples": args.samples, "val_samples": args.val_samples, "batch_size": args.batch_size, "seed": args.seed, "config": "tiny"}
    for modality in ("camera", "lidar"):
        t = time.perf_counter()
        s = TrainSettings(
            stage="perception", modality=modality, out=str(runs / modality), epochs=args.perception_epochs,
            heatmap_het_reduction=args.heatmap_het_reduction, **common,
        )
        r = train(s, scenes=scenes, val_scenes=val, progress=progress)
        times[f"perception_{modality}"] = time.perf_counter() - t
        stages[modality] = _stage_summary(r, runs / modality)
        log(f"{modality} expert: {r['step']} steps in {times[f'perception_{modality}']:.0f}s, normalisers {r['normalisers']}")
    t = time.perf_counter()
    s = TrainSettings(stage="fusion", experts=(str(runs / "camera"), str(runs / "lidar")), out=str(runs / "fusion"), epochs=args.fusion_epochs, **common)
    r = train(s, scenes=scenes, progress=progress)
    times["fusion"] = time.perf_counter() - t
    stages["fusion"] = _stage_summary(r, runs / "fusion")
    log(f"fusion: {r['step']} steps in {times['fusion']:.0f}s")

    t = time.perf_counter()
    eval_settings = EvalSettings(routes=args.routes, frames=args.frames, seed=args.seed, batch_size=args.batch_size)
    eval_scenes = EvalScenes(args.routes, args.frames, cfg)
    result = evaluate(runs / "fusion", out / "eval", eval_settings, progress=progress, scenes=eval_scenes)
    times["evaluate"] = time.perf_counter() - t
    log(f"evaluation of {result['scenes']} held-out scenes in {times['evaluate']:.0f}s")

    diag = head_calibration(runs, SceneSet(scene_seeds("val", 4), cfg), args.seed)
    (out / "head_calibration.json").write_text(json.dumps(diag, indent=2) + "\n", "utf-8")
    for name in ("modes", "attention", "l1", "vwp"):
        shutil.copyfile(out / "eval" / f"{name}.png", out / f"{name}.png")
    wall = (time.perf_counter() - t0) / 60.0
    claims = {k: v for k, v in result["claims"].items() if k != "detail"}
    replication = {
        "v_ratio": result["v_ratio"],
        "claims": claims,
        "claims_detail": result["claims"]["detail"],
        "wall_minutes": wall,
        "stage_seconds": times,
        "settings": {**vars(args), "config": "tiny", "source": "corruptkit.datasets.synthetic", "eval": result["settings"], "eval_scenes": result["scenes"]},
        "machine": {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__, "python": platform.python_version()},
        "training": stages,
        "paper_v_ratio": PAPER_V_RATIO,
        "modes": result["modes"],
        "curves": result["curves"],
    }
    (out / "replication.json").write_text(json.dumps(replication, indent=2) + "\n", "utf-8")
    (out / "report.md").write_text(report(replication, out / "eval"), "utf-8")
    log(f"done in {wall:.1f} min -> {out / 'report.md'}; claims: {claims}")
    return 0


def log(msg: str) -> None:
    print(f"[replicate] {msg}", file=sys.stderr, flush=True)


def _stage_summary(result: dict[str, Any], run: Path) -> dict[str, Any]:
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    epochs = [r for r in records if r["kind"] == "epoch"]
    return {
        "steps": result["step"],
        "epochs": result["epoch"],
        "first_epoch_loss": epochs[0]["mean_loss"] if epochs else None,
        "last_epoch_loss": epochs[-1]["mean_loss"] if epochs else None,
        "phases": [r["phase"] for r in epochs],
        "normalisers": result.get("normalisers"),
        "epoch_log": epochs,
    }


def report(rep: dict[str, Any], eval_dir: Path) -> str:
    s, c = rep["settings"], rep["claims"]
    rows = [
        "| mode | K (%) | Vbar / Vbar_clean (here) | paper | delta t (here) |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rep["modes"]:
        rows.append(f"| {r['mode']} | {r['K']:.1f} | {r['v_ratio']:.2f}x | {PAPER_V_RATIO[r['mode']]}x | {r['delta_t']:+.3f} |")
    d = rep["claims_detail"]
    lines = [
        "# VG-SAF small-scale replication (tiny config, synthetic scenes, CPU)",
        "",
        f"Command: `.venv/bin/python benchmarks/replicate.py --out {s['out']}` "
        f"(samples {s['samples']}, perception epochs {s['perception_epochs']} of the paper's 140, fusion epochs "
        f"{s['fusion_epochs']} of 100, batch {s['batch_size']}, {s['eval_scenes']} held-out scenes = {s['routes']} routes x "
        f"{s['frames']} frames, heatmap L_het reduction {s['heatmap_het_reduction']}, torch threads {rep['machine']['torch_threads']}). Wall time **{rep['wall_minutes']:.1f} min**.",
        "",
        "## The paper's claims on this run",
        "",
        "| claim | holds here |",
        "|---|---|",
        *[f"| {CLAIM_TEXT[k]} (`{k}`) | {'yes' if v else '**no**'} |" for k, v in c.items()],
        "",
        f"Modes at >= 3x: {d['modes_at_least_3x']} of {d['modes']}. Median L1 at K = {d['l1_at_K']:.0f} % (both corrupted): "
        + ", ".join(f"{k} {v:.3f} m" for k, v in d["l1_median_both"].items())
        + f". Spearman rank correlation of median V_wp with K (both corrupted): {d['vwp_spearman_both']:.2f}.",
        "",
        "## (a) Per-mode reliability response (Table II)",
        "",
        *rows,
        "",
        "![modes](modes.png)",
        "",
        "## (b) Mean attention vs K",
        "",
        "![attention](attention.png)",
        "",
        (eval_dir / "attention.md").read_text(),
        "## (c) Median waypoint L1 vs K",
        "",
        "![l1](l1.png)",
        "",
        (eval_dir / "l1.md").read_text(),
        "## (d) V_wp vs K",
        "",
        "![vwp](vwp.png)",
        "",
        (eval_dir / "vwp.md").read_text(),
        "## Training",
        "",
        "| stage | steps | phases per epoch | first-epoch loss | last-epoch loss | seconds |",
        "|---|---:|---|---:|---:|---:|",
    ]
    for name, key in (("camera", "perception_camera"), ("lidar", "perception_lidar"), ("fusion", "fusion")):
        t = rep["training"][name]
        lines.append(f"| {name} | {t['steps']} | {''.join(map(str, t['phases']))} | {t['first_epoch_loss']:.3f} | {t['last_epoch_loss']:.3f} | {rep['stage_seconds'][key]:.0f} |")
    lines += ["", f"Normalisers frozen into the fusion stage: {json.dumps({**rep['training']['camera']['normalisers'], **rep['training']['lidar']['normalisers']})}", ""]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
