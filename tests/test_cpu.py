"""torchcam3d.cpu: the allocator, the OpenMP wait policy and thread counts."""

import os
import subprocess
import sys

import pytest
import torch

from torchcam3d import cpu as cpu_module


def _run(code: str, env_policy: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if env_policy is not None:
        env["OMP_WAIT_POLICY"] = env_policy
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    return res.stdout.strip()


def test_passive_wait_is_set_before_torch_and_kept_when_the_user_chose():
    code = ("import os, torchcam3d.cpu as t; ok = t.prefer_passive_wait(); "
            "print(ok, os.environ.get('OMP_WAIT_POLICY'))")
    assert _run(code, None) == "True PASSIVE"
    assert _run(code, "ACTIVE") == "False ACTIVE"  # the user's choice wins
    assert _run(code, "passive") == "True passive"


def test_passive_wait_after_torch_does_not_pretend():
    code = ("import os, torch, torchcam3d.cpu as t; ok = t.prefer_passive_wait(); "
            "print(ok, os.environ.get('OMP_WAIT_POLICY'))")
    assert _run(code, None) == "False None"  # too late: OpenMP has read its environment


def test_the_command_sets_passive_wait_before_it_imports_torch(tmp_path):
    code = ("import os, sys, torchcam3d.cli as c; "
            f"rc = c.main(['calibrate', {str(tmp_path / 'missing.png')!r}]); "
            "print(rc, 'torch' in sys.modules, os.environ.get('OMP_WAIT_POLICY'))")
    assert _run(code, None).splitlines()[-1] == "2 False PASSIVE"
    assert _run(code, "ACTIVE").splitlines()[-1] == "2 False ACTIVE"


def test_torch_threads_scopes_the_count():
    before = torch.get_num_threads()
    with cpu_module.torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with cpu_module.torch_threads(0):  # 0: unchanged
        assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), cpu_module.torch_threads(1):
        raise RuntimeError("restored on errors too")
    assert torch.get_num_threads() == before
