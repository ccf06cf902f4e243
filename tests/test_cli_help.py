"""``torchcam3d --help`` builds every parser without importing torch (or tensorboard)."""

import subprocess
import sys

import pytest

from torchcam3d import cli


def _imported(argv):
    res = subprocess.run([sys.executable, "-X", "importtime", "-m", "torchcam3d", *argv],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    names = {line.rsplit("|", 1)[-1].strip() for line in res.stderr.splitlines()
             if line.startswith("import time:")}
    return names, res.stdout


@pytest.mark.parametrize("argv", [["--help"], ["refine", "--help"], ["planar", "--help"]])
def test_help_imports_neither_torch_nor_tensorboard(argv):
    names, out = _imported(argv)
    assert "torchcam3d.cli" in names  # the import trace was read
    heavy = sorted(n for n in names if n.split(".")[0] in {"torch", "tensorboard", "numpy"})
    assert heavy == []
    assert out.startswith("usage: torchcam3d")


@pytest.mark.parametrize("name", ["demo", "refine", "splat", "planar"])
def test_every_training_subcommand_offers_log(name, capsys):
    with pytest.raises(SystemExit):
        cli.main([name, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--log {none,tensorboard}" in text
    assert "pip install torchcam3d[tensorboard]) (default: none)" in text
    with pytest.raises(SystemExit) as info:
        cli.main([name, "--log", "wandb"])
    assert info.value.code == 2
