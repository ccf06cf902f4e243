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
