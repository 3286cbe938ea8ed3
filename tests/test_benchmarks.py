"""benchmarks/reference.py's table from its two sides' figures (the timing itself needs PyTorch and a GPU)."""

import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import common  # noqa: E402
import reference  # noqa: E402


def test_reference_table_derives_each_algorithms_frame_from_the_sides_figures(tmp_path, monkeypatch):
    sides = {"reference": {"update_ms": 30.0, "patchail_update_ms": 70.0, "act_ms": 1.0, "torch": "t",
                           "env_ms": 4.0, "env_rendered": True, "gl": "egl", "physics_ms": 0.1},
             "ours": {"update_ms": 6.0, "patchail_update_ms": 40.0, "act_ms": 0.5, "env_ms": 1.5}}
    monkeypatch.setattr(reference, "_side", lambda args, side, **env: sides[side])
    out = tmp_path / "BENCHMARKS.md"
    monkeypatch.setattr(common, "BENCHMARKS_MD", out)
    (tmp_path / "agents").mkdir()
    (tmp_path / "agents" / "drail.py").write_text("")
    reference.main(["--reference-dir", str(tmp_path), "--env-frames", "10"])
    rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[1:] for line in out.read_text().splitlines()
            if line.startswith("| ")}
    assert rows["update, PatchAIL-W, batch 256 (ms)"][:3] == ["70.00", "40.00", "1.8x |"]
    # LAIfO: 4 + 1 + 30 / 2 = 20 and 1.5 + 0.5 + 6 / 2 = 5; PatchAIL-W: 4 + 1 + 35 = 40 and 1.5 + 0.5 + 20 = 22
    assert rows["per frame: env + act + update / 2 (ms)"][:2] == ["20.00", "5.00"]
    assert rows["per frame, PatchAIL-W: env + act + its update / 2 (ms)"][:3] == ["40.00", "22.00", "1.8x |"]
    assert rows["a PatchAIL-W frame over a LAIfO frame, from the two sums above"][:2] == ["2.00", "4.40"]
