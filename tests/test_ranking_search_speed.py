"""The K-subset search for rankings chooses what it chose before the suffix sets' logsumexps were shared:
``RankingModel.log_probs`` against a copy of its earlier implementation, on seeded problems."""

from __future__ import annotations

import pytest
import torch

from credtorch.belief import evidence
from credtorch.belief.evidence import RankingModel, plackett_luce_log_prob
from credtorch.queries.acquisition import best_query_among


def old_log_probs(self, features, w):
    """The earlier ``RankingModel.log_probs``: Plackett-Luce of every ranking by ``logcumsumexp``."""
    k = int(features.shape[1])
    perms = torch.tensor(self.answers(k))
    u = evidence._utilities(features, w, self.temperature)
    return plackett_luce_log_prob(u[:, perms]).transpose(-1, -2)


@pytest.mark.parametrize("seed, m, k", [(0, 12, 3), (1, 10, 3), (2, 8, 4), (3, 7, 5)])
@pytest.mark.parametrize("acquisition", ["mutual_information", "volume_removal", "disagreement"])
def test_the_chosen_ranking_is_the_old_one(monkeypatch, seed, m, k, acquisition):
    g = torch.Generator().manual_seed(seed)
    f = torch.randn(m, 4, generator=g, dtype=torch.float64) * 3
    samples = torch.randn(800, 4, generator=g, dtype=torch.float64) * 0.5
    new = best_query_among(f, samples, k, "ranking", acquisition)
    lp_new = RankingModel().log_probs(f[:3].unsqueeze(0), samples)
    monkeypatch.setattr(RankingModel, "log_probs", old_log_probs)
    old = best_query_among(f, samples, k, "ranking", acquisition)
    assert new[0] == old[0]
    assert torch.allclose(new[2], old[2], atol=1e-12, rtol=0)
    assert torch.allclose(lp_new, old_log_probs(RankingModel(), f[:3].unsqueeze(0), samples), atol=1e-12, rtol=0)
