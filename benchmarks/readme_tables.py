"""Print the README's benchmark tables from the JSON files the benchmark scripts wrote.

    python benchmarks/readme_tables.py [--results benchmarks/results] [--write README.md]

Reads bench_camera.json, bench_scaling.json, bench_lidar.json, bench_scene.json and bench_generate.json (whichever
exist) and prints the Markdown tables of the README's "Benchmarks" section; with ``--write README.md``
it replaces the blocks between ``<!-- bench_camera -->`` and ``<!-- /bench_camera -->`` (and so on)
in place, so a re-run on a quieter machine updates the README with no number typed by hand.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def _load(folder: Path, name: str) -> dict[str, Any] | None:
    p = folder / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def _s(d: dict[str, float], digits: int = 2) -> str:
    return f"{d['median']:.{digits}f} ({d['min']:.{digits}f}-{d['max']:.{digits}f})"


def camera(res: dict[str, Any]) -> list[str]:
    meta = res["meta"]
    out = [f"Camera modes against albumentations {meta.get('albumentations', '?')}, one thread, {meta.get('clock', 'wall')} time, {meta['runs']} interleaved "
           f"runs: median (min-max across runs); load average {meta.get('loadavg_1min_at_start', float('nan')):.1f} at start, "
           f"{meta.get('loadavg_1min_at_end', float('nan')):.1f} at end.", "",
           "| size | mode | case | ours (ms) | albumentations counterpart | theirs (ms) | ours / theirs | <= 0.5x |",
           "|---|---|---|---:|---|---:|---:|---|"]
    for r in res["rows"]:
        size = f"{r['size'][0]} x {r['size'][1]}"
        mode = r["mode"].split("/")[1]
        if "ratio" not in r:
            out.append(f"| {size} | {mode} | {r['case']} | {_s(r['ours_ms'])} | - | - | - | |")
            continue
        verdict = "yes" if r["target_met"] and r["target_applies"] else ("(theirs <= 0.3 ms)" if not r["target_applies"] else "**no**")
        if r.get("role") == "floor":
            verdict = "floor (no target)"
        out.append(f"| {size} | {mode} | {r['case']} | {_s(r['ours_ms'])} | {r['counterpart']} | {_s(r['theirs_ms'])} | "
                   f"{_s(r['ratio'])} | {verdict} |")
    if res.get("fixed_cost"):
        out += ["", "Fixed cost of `ck.corrupt` around the kernel at 160 x 704 (`ck.corrupt` minus the mode's own `apply` on "
                "the same params, interleaved; it includes the mode's own parameter draw and severity solve):", "",
                "| mode | ck.corrupt (ms) | fixed cost (ms) | <= 0.05 ms | of which the mode's own draw and solve (ms) | the rest: checks, params, K (ms) |",
                "|---|---:|---:|---|---:|---:|"]
        for f in res["fixed_cost"]:
            extra = (f" {_s(f['mode_sample_ms'], 3)} | {_s(f['core_ms'], 3)} |" if "core_ms" in f else " - | - |")
            out.append(f"| {f['mode'].split('/')[1]} | {_s(f['corrupt_ms'], 3)} | {_s(f['fixed_ms'], 3)} | "
                       f"{'yes' if f['target_met'] else '**no**'} |" + extra)
    return out


def scaling(res: dict[str, Any]) -> list[str]:
    out: list[str] = []
    if "camera" in res:
        out += [f"Cost against pixels ({res['meta'].get('clock', 'wall')} time; 80 x 352, 160 x 704, 375 x 1242, 900 x 1600; "
                "exponent = slope of log time on log pixels, 1 = linear):", "",
                "| camera mode | ours (ms) | exponent | albumentations peer | peer (ms) | peer exponent |", "|---|---:|---:|---|---:|---:|"]
        for r in res["camera"]:
            ours = " / ".join(f"{v:.2f}" for v in r["ours_ms"])
            peer = " / ".join(f"{v:.2f}" for v in r["peer_ms"]) if r["peer_ms"] else "-"
            pe = f"{r['peer_exponent']:.2f}" if "peer_exponent" in r else "-"
            out.append(f"| {r['mode'].split('/')[1]} | {ours} | {r['ours_exponent']:.2f} | {r['peer'] or '-'} | {peer} | {pe} |")
    if "lidar" in res:
        counts = " / ".join(f"{n // 1000}k" for n in res["lidar"][0]["points"])
        out += ["", f"Cost against points ({counts}; no albumentations peer exists for point clouds, so each point mode "
                "stands beside `encode_bev` of the same cloud, the floor of any point mode that hands back a BEV):", "",
                "| LiDAR point mode | ms | exponent | x encode_bev |", "|---|---:|---:|---:|"]
        for r in res["lidar"]:
            ms = " / ".join(f"{v:.2f}" for v in r["ms"])
            over = " / ".join(f"{v:.1f}" for v in r.get("over_encode_bev", [])) or "1"
            out.append(f"| {r['mode'].split('/')[-1]} | {ms} | {r['exponent']:.2f} | {over} |")
    return out


def lidar(res: dict[str, Any]) -> list[str]:
    rows: dict[str, dict[str, dict[str, Any]]] = {}
    for r in res["results"]:
        key = r["input"] if r["input"] == "bev" else f"points/{r.get('ground_z', 'given')}"
        rows.setdefault(r["mode"], {})[key] = r
    runs = res.get("runs", 1)
    how = (f"{runs} runs of {res.get('repeat', '?')} calls: median of the runs' medians (min-max across runs)" if runs > 1
           else "median of the timed calls, min in brackets")
    load = (f"; load average {res['loadavg_1min_at_start']:.1f} at start, {res['loadavg_1min_at_end']:.1f} at end"
            if "loadavg_1min_at_start" in res else "")
    out = [f"LiDAR modes on {res['source']} ({res.get('clock', 'wall')} time, one thread, `ck.corrupt` with a K target cycled "
           f"through the Table II K and the training range; {how}; `encode_bev` of the same 120k points: "
           f"{res['encode_bev_120k_median_ms']:.2f} ms{load}):", "",
           "| mode | 2 x 256 x 256 BEV (ms) | <= 1 ms | 120k points, source's ground z (ms) | 120k points, plane fitted (ms) | <= 5 ms | points / BEV | <= 3x |",
           "|---|---:|---|---:|---:|---|---:|---|"]

    def cell(r: dict[str, Any] | None) -> str:
        if not r:
            return "-"
        if "run_min_ms" in r:
            return f"{r['median_ms']:.2f} ({r['run_min_ms']:.2f}-{r['run_max_ms']:.2f})"
        return f"{r['median_ms']:.2f} ({r['min_ms']:.2f})"

    for mode, by in rows.items():
        b, g, f = by.get("bev"), by.get("points/given"), by.get("points/fitted")
        ratio = g["median_ms"] / b["median_ms"] if b and g else float("nan")
        out.append(f"| {mode.split('/')[1]} | {cell(b)} | {'yes' if b and b['median_ms'] <= 1.0 else '**no**'} | {cell(g)} | {cell(f)} | "
                   f"{'yes' if g and g['median_ms'] <= 5.0 else '**no**'} | {ratio:.2f} | {'yes' if ratio <= 3.0 else '**no**'} |")
    return out


def scene(res: dict[str, Any]) -> list[str]:
    b = res["bev"]
    out = [f"BEV encoders on a {b['points'] // 1000}k-point scan (numpy {b.get('numpy', '?')}; median, min in brackets):", "",
           "| encoder | ms |", "|---|---:|"]
    for key, label in (("encode_bev", "`encode_bev`"), ("encode_transfuser", "`encode_transfuser`"),
                       ("naive_ufunc_at_encoder", "textbook `np.maximum.at` / `np.add.at` on (row, col) index tuples"),
                       ("textbook_flat_ufunc_at_encoder", "the same on flat cell indices (numpy's indexed fast path)"),
                       ("estimate_ground_z", "`estimate_ground_z`")):
        if key in b:
            out.append(f"| {label} | {b[key]['median_ms']:.2f} ({b[key]['min_ms']:.2f}) |")
    if "synthetic" in res:
        s = res["synthetic"]
        out += ["", f"One synthetic frame (160 x 704 camera + 64-beam LiDAR): {s['camera_plus_lidar_160x704_64beams']['median_ms']:.0f} ms "
                f"without labels, {s['full_frame_with_labels']['median_ms']:.0f} ms with them (median; min "
                f"{s['camera_plus_lidar_160x704_64beams']['min_ms']:.0f} / {s['full_frame_with_labels']['min_ms']:.0f}); "
                f"the first frame of a new street {s['first_frame_of_new_seed_ms']:.0f} ms."]
    return out


def generate(res: dict[str, Any]) -> list[str]:
    shards = ", ".join(f"{s['source']} {s['shards']} x {s['rows_per_shard']} rows" for s in res["sources"])
    out = [f"Generation at `--size 160x704`, one corruption per sample, shards: {shards} [{res['cpus']} CPUs, load average "
           f"{res['loadavg_1min_at_start']:.1f} at start, {res['loadavg_1min_at_end']:.1f} at end]:", "",
           "| source | samples | 1 worker (samples/s) | 2 workers (samples/s) | speed-up (from CPU time) | "
           "`corruptkit generate` in a fresh process: speed-up (from CPU time) | CPU ms per sample, 1w / 2w | "
           "samples per CPU-second | kB per sample | fresh process to first sample (s) |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s in res["sources"]:
        fs = s["first_sample"]
        first = f"{fs['process_start_to_first_row_s']:.2f}" if "process_start_to_first_row_s" in fs else "-"
        def sp(d: dict[str, Any]) -> str:
            cpu = f" (x{d['speedup_2w_cpu_bound']:.2f})" if "speedup_2w_cpu_bound" in d else ""
            return f"x{d['speedup_2w']:.2f}{cpu}"

        cli = sp(s["cli"]) if isinstance(s.get("cli"), dict) and "speedup_2w" in s["cli"] else "-"
        out.append(f"| {s['source']} | {s['samples']} | {s['samples_per_s_1w']:.1f} | {s['samples_per_s_2w']:.1f} | "
                   f"{sp(s)} | {cli} | {s['cpu_ms_per_sample_1w']:.1f} / {s['cpu_ms_per_sample_2w']:.1f} | "
                   f"{1e3 / s['cpu_ms_per_sample_1w']:.0f} | {s['bytes_per_sample'] / 1e3:.0f} | {first} |")
    for s in res["sources"]:
        if "corruptions_per_frame" in s:
            out += ["", f"{s['source']} with `--corruptions-per-frame {s['corruptions_per_frame']}` (one worker): "
                    f"{s['samples_per_s_1w_per_frame']:.1f} samples/s, {1e3 / s['cpu_ms_per_sample_1w_per_frame']:.0f} per CPU-second."]
    return out


def tables(folder: Path) -> dict[str, str]:
    """{script name: its Markdown block} for the JSON files present in ``folder``."""
    out = {}
    for name, fn in (("bench_camera", camera), ("bench_scaling", scaling), ("bench_lidar", lidar), ("bench_scene", scene), ("bench_generate", generate)):
        res = _load(folder, name)
        if res is None:
            continue
        try:
            lines = fn(res)
        except KeyError as exc:  # a JSON from an older version of the script
            lines = [f"({name}.json lacks {exc}; re-run benchmarks/{name}.py)"]
        out[name] = "\n".join(lines)
    return out


def write_into(readme: Path, blocks: dict[str, str]) -> list[str]:
    """Replace the text between ``<!-- NAME -->`` and ``<!-- /NAME -->`` in ``readme`` by each block."""
    text = readme.read_text()
    done = []
    for name, block in blocks.items():
        start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
        i, j = text.find(start), text.find(end)
        if i < 0 or j < i:
            continue
        text = text[: i + len(start)] + "\n" + block + "\n" + text[j:]
        done.append(name)
    readme.write_text(text)
    return done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default=str(Path(__file__).parent / "results"))
    ap.add_argument("--write", default=None, metavar="README", help="replace the marked blocks of this file instead of printing")
    args = ap.parse_args()
    blocks = tables(Path(args.results))
    if args.write:
        print("updated:", ", ".join(write_into(Path(args.write), blocks)) or "nothing (no markers found)")
        return
    for name, block in blocks.items():
        print(f"<!-- {name} -->\n{block}\n<!-- /{name} -->\n")


if __name__ == "__main__":
    main()
