"""The README's API block runs as written (on a test frame and BEV)."""

from pathlib import Path

from _frames import camera_frame, lidar_bev

README = Path(__file__).resolve().parents[1] / "README.md"


def _block_after(heading: str) -> str:
    text = README.read_text()
    section = text.split(heading, 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_api_in_five_lines_runs():
    code = _block_after("## The API in five lines")
    assert len([line for line in code.splitlines() if line.strip()]) == 5
    scope = {"frame": camera_frame(0), "bev": lidar_bev(0)}
    exec(compile(code, "README.md", "exec"), scope)
    r = scope["r"]
    assert r.modality == "lidar" and r.mask.shape == (256, 256)


def test_departures_table_matches_the_catalog():
    import corruptkit as ck

    section = README.read_text().split("### Departures from the paper's text", 1)[1].split("\n## ", 1)[0]
    rows = {line.split("|")[1].strip().strip("`"): line.split("|", 2)[2].rsplit("|", 1)[0].strip() for line in section.splitlines() if line.startswith("| `")}
    expected = {s.qualified: s.departure for s in ck.catalog() if s.departure}
    assert rows == expected
