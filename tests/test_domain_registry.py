"""A domain of one's own: a small tabular domain registered without editing credtorch runs all five methods;
a domain without a design space says so in one line."""

from dataclasses import dataclass
from importlib.metadata import EntryPoint

import pytest
import torch

from credtorch.belief.belief import Belief
from credtorch.envs import load_environment
from credtorch.envs.base import Environment
from credtorch.envs.mdp import TabularMDP
from credtorch.envs import registry
from credtorch.errors import CredError
from credtorch.queries.methods import DEFAULT_TEST_MAPS, DEFAULT_TRAIN_MAP, METHODS, default_methods, make_generator
from credtorch.envs.design_space import DesignSpace


# -- the whole domain: a map, its compilation, and a design space (under 50 lines) ----------------------
@dataclass(frozen=True)
class Ridge:
    """A 3 x 4 grid walked right or down from the top-left to the bottom-right cell. Entering cell (r, c)
    yields the features (scenery, climb) = (theta_0 c / 3 + (1 - theta_0) r / 2, theta_1 r / 2)."""

    theta: tuple = (0.7, 0.4)
    name: str = "ridge"

    def to_mdp(self) -> TabularMDP:
        H, W = 3, 4
        s = torch.arange(H * W)
        r, c = s // W, s % W
        cell = torch.stack([self.theta[0] * c / (W - 1) + (1 - self.theta[0]) * r / (H - 1),
                            self.theta[1] * r / (H - 1)], 1).double()  # [S, 2]
        nxt = torch.stack([torch.where(c < W - 1, s + 1, s), torch.where(r < H - 1, s + W, s)], 1)  # right, down
        valid = nxt != s[:, None]
        return TabularMDP(self.name, nxt, cell[nxt] * valid[..., None], valid, start=0, goal=H * W - 1,
                          feature_names=("scenery", "climb"), state_labels=[(int(a), int(b)) for a, b in zip(r, c)],
                          action_labels=("right", "down"))


class RidgeSpace(DesignSpace):
    """theta in [0.05, 0.95]^2."""

    name = "ridge_theta"

    @property
    def bounds(self) -> torch.Tensor:
        return torch.tensor([[0.05, 0.05], [0.95, 0.95]], dtype=torch.float64)

    def environments(self, theta: torch.Tensor) -> list[TabularMDP]:
        return [Ridge(tuple(t.tolist()), f"ridge_{i}").to_mdp() for i, t in enumerate(theta)]


@pytest.fixture
def ridge():
    registry.register_domain("ridge", Ridge, maps={"ridge_flat": lambda: Ridge((0.5, 0.1), "ridge_flat")},
                             test_maps=("ridge_flat",), design_space=lambda template: RidgeSpace(), replace=True)
    registry.register_domain("ridge_plain", lambda: Ridge(name="ridge_plain"), replace=True)  # no design space
    yield
    registry.unregister_domain("ridge")
    registry.unregister_domain("ridge_plain")


# -- tests ----------------------------------------------------------------------------------------------
def test_the_registered_domain_loads_by_name(ridge):
    env = load_environment("ridge")
    assert isinstance(env, Environment) and isinstance(Ridge(), Environment)
    mdp = env.to_mdp()
    assert mdp.meta["domain"] == "ridge" and mdp.feature_names == ("scenery", "climb")
    assert load_environment("ridge_flat").to_mdp().meta["domain"] == "ridge"
    assert DEFAULT_TRAIN_MAP["ridge"] == "ridge" and DEFAULT_TEST_MAPS["ridge"] == ("ridge_flat",)
    assert DEFAULT_TEST_MAPS["ridge_plain"] == ("ridge_plain",)


@pytest.mark.parametrize("method", METHODS)
def test_the_five_methods_run_on_it(ridge, method):
    env = load_environment("ridge")
    rng = torch.Generator().manual_seed(0)
    belief = Belief.prior(2, rng, num_samples=200)
    gen = make_generator(method, "ridge", env)
    q = gen.propose(belief, env.to_mdp(), rng)
    assert q is not None and not torch.equal(q.a.features, q.b.features)
    assert 0.0 <= q.info_gain <= 0.6932
    if method in ("mbp-ed", "cred"):
        assert q.env.name.startswith("ridge_")  # a designed environment
    if method == "cred":  # no surrogate ships for a registered space: BO on exact planning, said in one line
        assert "no surrogate" in gen.note and "\n" not in gen.note


@pytest.mark.parametrize("method", ["mbp-ed", "cred"])
def test_design_without_a_design_space_is_one_line(ridge, method):
    with pytest.raises(CredError, match="offers no design space") as e:
        make_generator(method, "ridge_plain", load_environment("ridge_plain"))
    assert "\n" not in str(e.value)
    assert default_methods("ridge_plain") == ("rr", "mbp", "cr")
    assert default_methods("ridge") == METHODS


def test_an_experiment_spec_resolves_on_it(ridge):
    from credtorch.study.experiment import ExperimentSpec, plan_runs

    spec = ExperimentSpec("ridge", users=2, iterations=1).resolved()
    assert spec.train_map == "ridge" and spec.test_maps == ("ridge_flat",) and spec.model == "route-cost"
    users, runs = plan_runs(spec)
    assert users.shape == (2, 2) and len(runs) == 2 * len(METHODS)
    with pytest.raises(CredError, match="offers no design space"):
        ExperimentSpec("ridge_plain").resolved()


def test_bad_names_are_one_line(ridge):
    with pytest.raises(CredError, match="unknown domain 'nowhere'"):
        make_generator("rr", "nowhere")
    with pytest.raises(CredError, match="built-in domain or bundled map"):
        registry.register_domain("gridworld", Ridge)
    with pytest.raises(CredError, match="registered already"):
        registry.register_domain("ridge", Ridge)
    registry.register_domain("broken", lambda: 42, replace=True)
    try:
        with pytest.raises(CredError, match="has no to_mdp"):
            load_environment("broken")
    finally:
        registry.unregister_domain("broken")


def test_maps_list_shows_registered_domains(ridge, capsys):
    """cred maps list: the bundled maps, then the mo: environments that compile (without importing
    MO-Gymnasium) and the registered domains' maps with their roles."""
    import subprocess
    import sys

    from credtorch.apps.cli import main

    assert main(["maps", "list"]) == 0
    rows = [line.split(None, 2) for line in capsys.readouterr().out.splitlines()]
    rows = {(name, domain): rest for name, domain, rest in rows}
    assert rows[("ridge", "ridge")].startswith("training map")
    assert rows[("ridge_flat", "ridge")].startswith("test map")
    assert rows[("ridge_plain", "ridge_plain")].startswith("training map")
    assert rows[("mo:four-room-v0", "mo:four-room-v0")].startswith("training map")
    assert rows[("mo:deep-sea-treasure-concave-v0", "mo:deep-sea-treasure-v0")].startswith("test map")
    assert "arid_highlands" in {name for name, _ in rows}
    code = ("import sys; from credtorch.apps.cli import main; main(['maps', 'list']); "
            "print('gymnasium' in sys.modules, 'mo_gymnasium' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines()[-1] == "False False"


def _register_from_entry_point():
    registry.register_domain("ridge_ep", lambda: Ridge(name="ridge_ep"), replace=True)


def test_an_entry_point_registers_lazily(monkeypatch):
    import importlib.metadata

    ep = EntryPoint("ridge_ep", f"{__name__}:_register_from_entry_point", registry.ENTRY_POINT_GROUP)  # no 2nd copy
    monkeypatch.setattr(importlib.metadata, "entry_points",
                        lambda group=None: [ep] if group == registry.ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(registry, "_entry_points_read", False)
    try:
        assert load_environment("ridge_ep").to_mdp().meta["domain"] == "ridge_ep"
        assert registry.worker_registrations(["ridge_ep"]) == ()  # a worker process reads the entry points itself
    finally:
        registry.unregister_domain("ridge_ep")


# -- registered domains in worker processes ---------------------------------------------------------------
# registered by this module's top-level code, with a lambda: a worker process imports this module
registry.register_domain("ridge_top", lambda: Ridge(name="ridge_top"), replace=True)


def _ridge_fn() -> Ridge:
    return Ridge((0.6, 0.3), "ridge_fn")


def test_registered_domains_reach_two_workers():
    """``ridge_top`` (registered on import of this module, with a lambda) and ``ridge_fn`` (registered inside
    this test, with a module-level function, which pickles) run in two spawned worker processes, with the
    same results as in this process."""
    from credtorch.study.experiment import ExperimentSpec, run_experiments

    registry.register_domain("ridge_fn", _ridge_fn, replace=True)
    try:
        specs = [ExperimentSpec("ridge_top", users=1, iterations=2, methods=("rr", "cr"), metric_samples=20),
                 ExperimentSpec("ridge_fn", users=1, iterations=2, methods=("cr",), metric_samples=20)]
        assert [r[:2] for r in registry.worker_registrations(["ridge_top", "ridge_fn"])] == \
            [("ridge_top", "test_domain_registry"), ("ridge_fn", "test_domain_registry")]
        spawned = run_experiments(specs, workers=2)
        here = run_experiments(specs, workers=1)
    finally:
        registry.unregister_domain("ridge_fn")
    for a, b in zip(spawned, here):
        assert a["methods"] == b["methods"] and a["train_map"] == b["train_map"]
        assert a["runs"] == b["runs"]


def test_a_domain_that_cannot_reach_the_workers_is_one_line():
    registry.register_domain("ridge_local", lambda: Ridge(name="ridge_local"), replace=True)  # in a function
    regs = registry.worker_registrations(["ridge_local", "mo:fruit-tree-v0", "gridworld"])
    assert [(name, pickled) for name, _, pickled in regs] == [("ridge_local", None)]  # a lambda does not pickle
    registry.unregister_domain("ridge_local")  # as in a fresh worker process
    with pytest.raises(CredError, match="'ridge_local' does not reach the worker processes") as e:
        registry.apply_registrations(regs)
    assert "\n" not in str(e.value) and "--workers 1" in str(e.value)
