import runpy
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name, args", [
    ("barf_planar.py", ["iterations=2", "crop=32", "grid_resolutions=[4, 8]", "log_every=1",
                        "threads=1"]),
    ("barf_lego.py", ["iterations=2", "grid_resolutions=[4, 8]", "rays_per_batch=16",
                      "num_samples=4", "holdout_every=0", "log_every=1", "threads=1"]),
])
def test_example_runs(name, args, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [name, *args])
    runpy.run_path(str(ROOT / "examples" / name), run_name="__main__")
    out = capsys.readouterr().out
    assert "error" in out
