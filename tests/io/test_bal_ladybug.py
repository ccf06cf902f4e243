"""BAL's real Ladybug-49 problem: read it, and solve it with bundle_adjust to Ceres' cost.

The file is not in the repository (see tests/data/bal/README.md); these tests skip without it.
Reference costs were recorded with pycolmap 4.2.1's default Ceres bundle adjuster
(``benchmarks/bench_ba.py``): intrinsics fixed, camera 0 fixed, the observations whose point lies
behind its camera at the start dropped (COLMAP's cost is zero there), sum of squared residuals.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest
import torch

from torchcam3d.io.bal import BALProblem, read_bal
from torchcam3d.optim.bundle import BundleAdjustConfig, bundle_adjust

_NAME = "problem-49-7776-pre.txt"
_ROOT = Path(__file__).resolve().parents[2]
# Ceres (pycolmap 4.2.1), function tolerance 1e-6, gradient 1e-10, parameter 1e-8: 7 iterations
CERES_COST = 32661.197625749868
# Ceres with function tolerance 1e-12 (10 iterations): the minimum
CERES_MINIMUM = 32661.193390720582


def _find() -> Path | None:
    env = os.environ.get("TORCHCAM3D_BAL_LADYBUG49")
    candidates = [Path(env)] if env else []
    for folder in (_ROOT / "tests" / "data" / "bal", _ROOT / "peers" / "bal"):
        candidates += [folder / (_NAME + ".bz2"), folder / _NAME]
    return next((p for p in candidates if p.is_file()), None)


@pytest.fixture(scope="module")
def ladybug() -> BALProblem:
    path = _find()
    if path is None:
        pytest.skip(f"{_NAME}(.bz2) not found (tests/data/bal/README.md)")
    return read_bal(path)


def _in_front(prob: BALProblem) -> BALProblem:
    """The observations whose point is in front of its camera, and the points left with two or
    more of them (renumbered)."""
    cams = prob.cameras()
    T = cams.cam_from_world[prob.camera_index]
    z = (T[:, 2, :3] * prob.points_world[prob.point_index]).sum(-1) + T[:, 2, 3]
    keep = z > 0
    counts = torch.bincount(prob.point_index[keep], minlength=prob.points_world.shape[0])
    keep &= counts[prob.point_index] >= 2
    used = torch.unique(prob.point_index[keep])
    renumber = torch.full((prob.points_world.shape[0],), -1, dtype=torch.long)
    renumber[used] = torch.arange(used.numel())
    return BALProblem(prob.camera_params, prob.points_world[used], prob.camera_index[keep],
                      renumber[prob.point_index[keep]], prob.observations[keep])


def test_ladybug49_reads_as_published(ladybug):
    assert ladybug.camera_params.shape == (49, 9)
    assert ladybug.points_world.shape == (7776, 3)
    assert ladybug.observations.shape == (31843, 2)
    assert torch.bincount(ladybug.point_index).min() >= 2
    path = _find()
    if path.suffix == ".txt":
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        assert digest == "96ca2845519d89d0727953d983427ab38a42c54991cd4d73e46a4221da3c61b4"
    front = _in_front(ladybug)
    assert front.observations.shape[0] == 31843 - 31  # 31 observations behind their camera
    assert front.points_world.shape[0] == 7776 - 10


def _solve(prob: BALProblem, **config):
    return bundle_adjust(prob.cameras(), prob.points_world, prob.camera_index, prob.point_index,
                         prob.pixels, config=BundleAdjustConfig(**config))


def test_ladybug49_fixed_intrinsics_reaches_ceres_cost(ladybug):
    prob = _in_front(ladybug)
    res = _solve(prob)  # the default stopping rule, the one Ceres ran with
    assert res.report.termination == "function_tolerance"
    assert res.iterations <= 7  # Ceres: 7
    assert res.cost <= CERES_COST  # measured 32661.19343, Ceres 32661.19763
    assert abs(res.cost - CERES_MINIMUM) <= 2e-9 * CERES_MINIMUM
    tight = _solve(prob, function_tolerance=1e-12)
    assert abs(tight.cost - CERES_MINIMUM) <= 1e-11 * CERES_MINIMUM
    assert bool((res.cameras.cam_from_world[0] == prob.cameras().cam_from_world[0]).all())
