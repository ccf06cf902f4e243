"""Smoke test of examples/render_bunny.py at a tiny size."""

from __future__ import annotations

import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "render_bunny.py"


def test_render_bunny_example_writes_png(tmp_path):
    spec = importlib.util.spec_from_file_location("render_bunny", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main(["--size", "40", "--splats", "2000", "--out", str(tmp_path / "bunny.png")])
    assert out.is_file() and out.stat().st_size > 1000
