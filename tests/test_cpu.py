"""torchcam3d.cpu: the allocator, the OpenMP wait policy and thread counts."""

import os
import subprocess
import sys

import pytest
import torch

import torchcam3d as tc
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


def test_set_threads_applies_and_checks():
    before = torch.get_num_threads()
    try:
        assert tc.set_threads(1) == 1
        assert torch.get_num_threads() == 1
        n = tc.set_threads("auto")
        assert 1 <= n <= cpu_module._usable_cores()
    finally:
        torch.set_num_threads(before)
    for bad in (0, -1, 1.5, True, "many", None):
        with pytest.raises(ValueError, match="threads"):
            tc.set_threads(bad)


def test_idle_cores_counts_other_processes_not_itself(monkeypatch):
    # Two readings of /proc/stat 100 jiffies apart on 2 CPUs: 150 of 200 busy.
    readings = iter([(1000, 2000), (1150, 2200)])
    monkeypatch.setattr(cpu_module, "_cpu_times", lambda: next(readings))
    monkeypatch.setattr(cpu_module, "_usable_cores", lambda: 2)
    monkeypatch.setattr(cpu_module.os, "cpu_count", lambda: 2)
    assert cpu_module.idle_cores(0.01) == pytest.approx(0.5, abs=0.05)
    # Off Linux (no /proc/stat): every usable core counts as idle.
    monkeypatch.setattr(cpu_module, "_cpu_times", lambda: None)
    assert cpu_module.idle_cores(0.01) == 2.0
    with pytest.raises(ValueError, match="sample_s"):
        cpu_module.idle_cores(0.0)


def test_recommended_threads_rounds_the_idle_cores_within_bounds(monkeypatch):
    monkeypatch.setattr(cpu_module, "_usable_cores", lambda: 8)
    for idle, cap, expected in [(0.1, None, 1), (1.6, None, 2), (7.9, None, 8), (7.9, 3, 3)]:
        monkeypatch.setattr(cpu_module, "idle_cores", lambda s, idle=idle: idle)
        assert cpu_module.recommended_threads(max_threads=cap) == expected
    for bad in (0, 2.5):
        with pytest.raises(ValueError, match="max_threads"):
            cpu_module.recommended_threads(max_threads=bad)


def test_cpu_times_reads_the_aggregate_line():
    parsed = cpu_module._cpu_times()
    if not os.path.exists("/proc/stat"):
        assert parsed is None
    else:
        busy, total = parsed
        assert 0 <= busy <= total


def test_tune_malloc_checks_its_sizes():
    for bad in (0, -1, 1.5, True, 33):
        with pytest.raises(ValueError, match="mmap_threshold_mib"):
            cpu_module.tune_malloc(mmap_threshold_mib=bad)
    with pytest.raises(ValueError, match="top_pad_mib"):
        cpu_module.tune_malloc(top_pad_mib=0)
    assert cpu_module.tune_malloc() is (cpu_module._glibc() is not None)


def test_import_tunes_malloc_unless_asked_not_to(monkeypatch):
    calls = []
    monkeypatch.setattr(cpu_module, "tune_malloc", lambda: calls.append(1) or True)
    monkeypatch.setenv("TORCHCAM3D_MALLOC", "default")
    tc._tune_allocator()
    assert calls == []
    monkeypatch.setenv("TORCHCAM3D_MALLOC", "")
    tc._tune_allocator()
    assert calls == [1]
