"""Smoke test of examples/fern_rendered.py on a few iterations of the fern config (slow: a
refinement run, its renders and a second run, about a minute)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
import torch

from torchcam3d.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "fern_rendered.py"


@pytest.mark.slow
def test_fern_rendered_example_trains_on_the_renders(tmp_path, capsys):
    run = tmp_path / "fern"
    settings = ["iterations=30", "test_iterations=1", "rays_per_batch=64", "num_samples=8"]
    assert cli_main(["refine", "--config", str(ROOT / "configs" / "barf_fern.yaml"), "--out",
                     str(run), "--no-progress", *[a for s in settings for a in ("--set", s)]]) == 0
    spec = importlib.util.spec_from_file_location("fern_rendered", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    seen = []
    render = module.rendered_views
    module.rendered_views = lambda path: seen.append(render(path)) or seen[-1]
    out = module.main([str(run), "iterations=20"])
    images, truth, scale = seen[0]
    assert images.shape == (18, 3, 189, 252) and truth.shape == (18, 4, 4)
    assert float(images.min()) >= 0 and float(images.max()) <= 1 and scale > 0
    R = truth[:, :3, :3]
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=R.dtype).expand_as(R),
                          atol=1e-5)
    assert math.isfinite(out["rotation_error_deg"]) and math.isfinite(
        out["translation_error_x100"])
    assert "iteration 20: rotation" in capsys.readouterr().out


def test_fern_rendered_example_refuses_a_folder_without_a_run(tmp_path):
    spec = importlib.util.spec_from_file_location("fern_rendered", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with pytest.raises(SystemExit, match="holds no checkpoint.pt"):
        module.main([str(tmp_path)])
    with pytest.raises(SystemExit, match="Usage"):
        module.main(["seed=1"])
