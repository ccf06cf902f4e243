"""Package-level behaviour: re-exports, lazy subpackages, the command line."""

from __future__ import annotations

import subprocess
import sys

import pytest

import torchcam3d as tc
from torchcam3d import cli


def test_every_name_in_all_resolves():
    for name in tc.__all__:
        assert getattr(tc, name) is not None


def test_unknown_attribute_raises():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        tc.nope  # noqa: B018


def test_lazy_subpackage_is_the_real_module():
    import torchcam3d.geometry as geometry

    assert tc.geometry is geometry


@pytest.mark.parametrize("name", sorted(cli.SUBCOMMANDS))
def test_every_subcommand_builds_its_parser(name, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main([name, "--help"])
    assert info.value.code == 0
    assert "usage: torchcam3d " + name in capsys.readouterr().out


def test_unknown_subcommand_fails():
    with pytest.raises(SystemExit) as info:
        cli.main(["no-such-command"])
    assert info.value.code == 2


def test_console_script_module_runs():
    out = subprocess.run(
        [sys.executable, "-m", "torchcam3d.cli", "--help"], capture_output=True, text=True, check=True
    )
    assert "demo" in out.stdout and "calibrate" in out.stdout


def test_readme_snippets_run_and_do_what_their_comments_say():
    # The README's python blocks are run as written, in order; then their comments are checked.
    import re
    from pathlib import Path

    import torch

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 2  # the first look in code, the rendering snippet
    scope: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), scope)  # noqa: S102
    n = scope["points"].shape[0]
    assert scope["pixels"].shape == (1, n, 2) and scope["depth"].shape == (1, n)
    torch.testing.assert_close(scope["back"][0], scope["points"], atol=1e-5, rtol=0)
    assert scope["origins"].shape == scope["directions"].shape == (1, 240, 320, 3)
    cam = scope["cam"]
    assert cam.delta.grad is not None and cam.delta.grad.abs().sum() > 0
    assert cam.dlog_focal.grad is not None
    exec(compile(blocks[1], "README.md", "exec"), scope)  # noqa: S102
    assert scope["alpha"].shape == (1, 128, 128)
    assert 0 < float(scope["alpha"].mean()) < 1
    assert scope["cam"].delta.grad is not None and scope["cam"].delta.grad.abs().sum() > 0
