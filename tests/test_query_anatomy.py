"""evaluate/query_anatomy.py: the size and direction decomposition of a query's information gain."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

from credtorch.belief.likelihood import BoltzmannLikelihood
from credtorch.queries.information import information_gain


def _module():
    spec = importlib.util.spec_from_file_location(
        "query_anatomy", Path(__file__).resolve().parents[1] / "evaluate" / "query_anatomy.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_direction_gain_is_the_gain_at_the_common_size():
    """With one user the common size is RR's own |psi|, so RR's direction gain is its gain; every
    method's values are recorded per user with a positive size."""
    res = _module().anatomy("street", users=1, seed=0, answers=(3,), methods=("rr", "cr"))
    v = res["values"]["3"]
    assert res["common_size"]["3"] == pytest.approx(v["rr"]["size"][0])
    assert v["rr"]["direction_gain"][0] == pytest.approx(v["rr"]["gain"][0], abs=1e-9)
    assert 0 <= v["cr"]["direction_gain"][0] <= 0.6932
    # CR's pair is far smaller than RR's here, so its direction gain (at RR's size) differs from its gain
    assert v["cr"]["size"][0] < 0.5 * v["rr"]["size"][0]
    assert v["cr"]["direction_gain"][0] > v["cr"]["gain"][0] + 0.01


def test_larger_feature_differences_make_answers_less_noisy():
    """The premise of the decomposition: for a direction through the belief's middle, scaling psi up
    raises the gain towards H(I) = log 2 (the answer noise E_w[H(I | w)] falls)."""
    g = torch.Generator().manual_seed(0)
    samples = torch.randn(4000, 3, generator=g, dtype=torch.float64) * 0.2 + torch.tensor([0.0, -0.5, -0.5],
                                                                                        dtype=torch.float64)
    u = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    gains = [float(information_gain(s * u, samples, BoltzmannLikelihood())[0]) for s in (1.0, 5.0, 25.0, 125.0)]
    assert gains == sorted(gains) and gains[-1] > 0.6 and gains[0] < 0.05
