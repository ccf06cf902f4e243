"""pose_errors when the alignment is undefined (mutation-testing survivor)."""

import math

import pytest
import torch

from torchcam3d.refine.metrics import pose_errors


def _coincident(n=3):
    T = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    T[1, :3, :3] = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)
    return T  # every camera centre at the origin: no Sim(3) alignment


def test_undefined_alignment_gives_nan_errors_and_the_estimates_unaligned():
    est = _coincident()
    true = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    true[:, 0, 3] = torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64)
    out = pose_errors(est, true, undefined="nan")
    assert out["rotation_deg"].shape == (3,) and out["translation"].shape == (3,)
    assert all(math.isnan(v) for v in out["rotation_deg"].tolist())
    assert all(math.isnan(v) for v in out["translation"].tolist())
    assert out["rotation_deg"].dtype == torch.float64
    assert torch.equal(out["aligned"], est)


def test_undefined_alignment_raises_by_default():
    est = _coincident()
    true = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    true[:, 0, 3] = torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64)
    with pytest.raises(ValueError):
        pose_errors(est, true)
