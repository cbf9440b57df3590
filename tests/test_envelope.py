"""Envelope Q-learning's target and loss against a brute-force computation, and the meta-policy network's
checkpoint round trip."""

import numpy as np
import pytest
import torch

from credtorch.errors import CredError
from credtorch.nn.lightning.envelope_module import EnvelopeConfig, EnvelopeQLearning, simplex_weights
from credtorch.nn.mo_q_network import MOQConfig, WeightConditionedQ, load_mo_q, save_mo_q, serve_weights

gym = pytest.importorskip("gymnasium")


class Chain(gym.Env):
    """Two observations, three actions, a 2-vector reward: only a stand-in for the module's buffers."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Discrete(3)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, a):
        return np.full(2, a / 3, np.float32), np.array([a == 0, a == 2], np.float32), a == 1, False, {}


def module(**kw):
    kw = {"num_envs": 2, **kw}
    return EnvelopeQLearning(Chain, MOQConfig(2, 3, 2, 8, 2), EnvelopeConfig(steps=10, buffer_size=64, **kw))


def brute_force_target(m, r, o2, disc, w, W):
    """y = r + disc Q_target(s', a*, w*), (a*, w*) = argmax over a', w' in W of w . Q(s', a', w')."""
    best, arg = -float("inf"), None
    for j in range(W.shape[0]):
        q = m.net(o2[None], W[j][None])[0]  # [A, D]
        for a in range(q.shape[0]):
            v = float(w @ q[a])
            if v > best:
                best, arg = v, (j, a)
    j, a = arg
    return r + disc * m.target(o2[None], W[j][None])[0, a]


def test_the_envelope_target_and_loss_against_brute_force():
    torch.manual_seed(0)
    m = module()
    with torch.no_grad():  # a target network that differs from the online one
        for p in m.target.parameters():
            p.add_(0.1 * torch.randn_like(p))
    n = 5
    obs, o2 = torch.randn(n, 2), torch.randn(n, 2)
    actions = torch.tensor([0, 1, 2, 1, 0])
    rewards, done = torch.rand(n, 2), torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0])
    done = m.config.gamma * (1 - done)  # the discounts of one-step transitions
    W = torch.from_numpy(simplex_weights(np.random.default_rng(1), 3, 2))
    for lam in (0.0, 0.3, 1.0):
        m.homotopy = lambda lam=lam: lam
        loss = m.envelope_loss(obs, actions, rewards, o2, done, W)
        vec, scal, terms = 0.0, 0.0, 0
        for j in range(W.shape[0]):  # every transition with every sampled weight
            for i in range(n):
                y = brute_force_target(m, rewards[i], o2[i], done[i], W[j], W)
                q = m.net(obs[i][None], W[j][None])[0, actions[i]]
                vec += float(((q - y) ** 2).mean())
                scal += float((W[j] @ q - W[j] @ y) ** 2)
                terms += 1
        expected = (1 - lam) * vec / terms + lam * scal / terms
        assert float(loss) == pytest.approx(expected, rel=1e-5)


def test_collecting_stores_one_step_transitions_of_the_environment():
    m = module(learning_starts=1000, n_step=1)
    for _ in range(4):
        m._collect()
    assert m.size == 8
    a = m.act_buf[:8]
    np.testing.assert_array_equal(m.rew_buf[:8], np.stack([a == 0, a == 2], 1).astype(np.float32))
    np.testing.assert_allclose(m.disc_buf[:8], np.where(a == 1, 0.0, m.config.gamma), rtol=1e-6)
    np.testing.assert_allclose(m.next_buf[:8], np.repeat((a / 3)[:, None], 2, 1), rtol=1e-6)


def test_n_step_returns_are_the_discounted_sums():
    """A scripted copy: actions 0, 2, 0, 1 (terminal) give n=3 transitions with exact returns and discounts."""
    m = module(learning_starts=1000, n_step=3, num_envs=1)
    script = iter([0, 2, 0, 1])
    m.net.act = lambda obs, w: torch.tensor([next(script)])
    m.epsilon = lambda: 0.0
    for _ in range(4):
        m._collect()
    g = m.config.gamma
    r = {0: np.array([1.0, 0.0]), 2: np.array([0.0, 1.0]), 1: np.array([0.0, 0.0])}
    seq = [0, 2, 0, 1]
    assert m.size == 4  # starts 0 and 1 after 3 moves; 2 and 3 at the end (termination)
    expect = [(seq[0], r[0] + g * r[2] + g * g * r[0], g ** 3), (seq[1], r[2] + g * r[0] + g * g * r[1], 0.0),
              (seq[2], r[0] + g * r[1], 0.0), (seq[3], r[1], 0.0)]
    for i, (a, R, d) in enumerate(expect):
        assert m.act_buf[i] == a
        np.testing.assert_allclose(m.rew_buf[i], R, rtol=1e-6)
        assert m.disc_buf[i] == pytest.approx(d, rel=1e-6)


def test_the_same_seed_trains_the_same_network():
    import lightning as L

    nets = []
    for _ in range(2):
        m = module(learning_starts=4, batch_size=4, seed=7)
        L.Trainer(max_steps=10, accelerator="cpu", logger=False, enable_checkpointing=False,
                  enable_progress_bar=False, enable_model_summary=False).fit(m)
        nets.append(m.net.state_dict())
    for k in nets[0]:
        assert torch.equal(nets[0][k], nets[1][k])


def test_served_weights_are_the_orthant_projection_normalised():
    w = torch.tensor([[2.0, -1.0, 2.0], [-1.0, -2.0, -3.0], [0.0, 0.0, 5.0]])
    s = serve_weights(w)
    projected = torch.tensor([[0.5, 0.0, 0.5], [1 / 3, 1 / 3, 1 / 3], [0.0, 0.0, 1.0]])
    torch.testing.assert_close(s, 0.99 * projected + 0.01 / 3)
    torch.testing.assert_close(s.sum(-1), torch.ones(3))


def test_greedy_actions_maximise_the_scalarised_q():
    torch.manual_seed(1)
    net = WeightConditionedQ(MOQConfig(4, 5, 3, 16, 2))
    obs, w = torch.randn(20, 4), serve_weights(torch.rand(20, 3))
    a = net.act(obs, w)
    q = net(obs, w).double()
    scal = (q * w.double()[:, None]).sum(-1)
    assert torch.equal(a, scal.argmax(1))


def test_checkpoint_round_trip_and_a_bad_folder(tmp_path):
    net = WeightConditionedQ(MOQConfig(4, 5, 3, 16, 2, "x-v0"))
    save_mo_q(net, tmp_path / "ck", training={"steps": 1})
    back, doc = load_mo_q(tmp_path / "ck")
    assert doc["training"] == {"steps": 1} and back.config == net.config
    for k, v in net.state_dict().items():
        assert torch.equal(v, back.state_dict()[k])
    with pytest.raises(CredError, match="no meta-policy checkpoint"):
        load_mo_q(tmp_path / "none")


def test_fine_tuning_starts_from_a_copy_of_the_trained_network_on_its_scale():
    """``init_net``: the module trains a copy (the given network is left as it was), epsilon starts at
    ``initial_epsilon``, and stored rewards are multiplied by ``reward_scale``."""
    torch.manual_seed(0)
    trained = WeightConditionedQ(MOQConfig(2, 3, 2, 8, 2))
    before = {k: v.clone() for k, v in trained.state_dict().items()}
    m = EnvelopeQLearning(Chain, trained.config, EnvelopeConfig(steps=10, buffer_size=64, num_envs=2, n_step=1,
                                                                learning_starts=1000, initial_epsilon=0.2,
                                                                reward_scale=0.5), init_net=trained)
    assert m.net is not trained and all(torch.equal(v, m.net.state_dict()[k]) for k, v in before.items())
    assert m.epsilon() == pytest.approx(0.2)
    for _ in range(3):
        m._collect()
    a = m.act_buf[:6]
    np.testing.assert_array_equal(m.rew_buf[:6], 0.5 * np.stack([a == 0, a == 2], 1).astype(np.float32))
    with torch.no_grad():
        for p in m.net.parameters():
            p.add_(1.0)
    assert all(torch.equal(v, trained.state_dict()[k]) for k, v in before.items())
