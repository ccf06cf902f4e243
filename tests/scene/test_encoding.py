import math

import pytest
import torch

from torchcam3d import ShapeError
from torchcam3d.scene.encoding import CoarseToFineEncoding, c2f_weights, positional_encoding


@pytest.mark.parametrize("progress", [0.0, 0.05, 0.1, 0.17, 0.3, 0.42, 0.5, 0.8, 1.0])
def test_c2f_weights_match_formula(progress):
    L, s, e = 10, 0.1, 0.5
    w = c2f_weights(progress, L, s, e, dtype=torch.float64)
    alpha = L * (progress - s) / (e - s)
    expected = [(1 - math.cos(math.pi * min(max(alpha - k, 0.0), 1.0))) / 2 for k in range(L)]
    torch.testing.assert_close(w, torch.tensor(expected, dtype=torch.float64))


def test_c2f_weights_limits():
    assert torch.all(c2f_weights(0.0, 8, 0.0, 0.4) == 0)
    assert torch.all(c2f_weights(0.4, 8, 0.0, 0.4) == 1)
    w = c2f_weights(torch.tensor(0.25, dtype=torch.float64), 8, 0.0, 0.4)
    assert w.dtype == torch.float64 and torch.all(w[1:] <= w[:-1])


@pytest.mark.parametrize("bad", [dict(num_freqs=0), dict(start=0.5, end=0.5)])
def test_c2f_weights_rejects_bad_arguments(bad):
    args = dict(progress=0.1, num_freqs=4, start=0.0, end=0.4) | bad
    with pytest.raises(ValueError, match="num_freqs|end > start"):
        c2f_weights(**args)


def test_positional_encoding_values(dtype):
    x = torch.tensor([[0.25, -0.5]], dtype=dtype)
    enc = positional_encoding(x, 2)
    sin = [math.sin(math.pi * 0.25), math.sin(2 * math.pi * 0.25),
           math.sin(-math.pi * 0.5), math.sin(-2 * math.pi * 0.5)]
    cos = [math.cos(math.pi * 0.25), math.cos(2 * math.pi * 0.25),
           math.cos(-math.pi * 0.5), math.cos(-2 * math.pi * 0.5)]
    expected = torch.tensor([[0.25, -0.5] + sin + cos], dtype=dtype)
    torch.testing.assert_close(enc, expected)


def test_positional_encoding_weights_zero_bands_keep_raw_input():
    x = torch.randn(5, 3)
    enc = positional_encoding(x, 4, torch.zeros(4))
    assert torch.equal(enc[:, :3], x) and torch.all(enc[:, 3:] == 0)


def test_positional_encoding_rejects_wrong_weights():
    with pytest.raises(ShapeError, match="weights"):
        positional_encoding(torch.zeros(2, 3), 4, torch.ones(3))


def test_module_progress_is_a_buffer_and_drives_weights():
    enc = CoarseToFineEncoding(3, 10, (0.1, 0.5))
    enc.set_progress(0.3)
    assert "progress" in enc.state_dict()
    torch.testing.assert_close(enc.band_weights(), c2f_weights(0.3, 10, 0.1, 0.5))
    other = CoarseToFineEncoding(3, 10, (0.1, 0.5))
    other.load_state_dict(enc.state_dict())
    assert float(other.progress) == pytest.approx(0.3)
    assert CoarseToFineEncoding(3, 10, None).band_weights() is None


def test_module_rejects_wrong_input_dim():
    with pytest.raises(ShapeError, match=r"\(\.\.\., 3\)"):
        CoarseToFineEncoding(3, 2, None)(torch.zeros(4, 2))
