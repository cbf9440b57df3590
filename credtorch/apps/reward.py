"""The learned reward, for downstream planners: load it, score routes with it, plan with it, export it.

What CRED learns is a belief over the weights ``w`` of a linear reward ``R(xi) = w . Phi(xi)`` (paper,
Sec. III): adaptive Metropolis samples in the unit ball. A :class:`RewardModel` holds that belief as
samples ``[N, D]`` with the feature names they weigh, and what it was learned under (the training map, the
planning model, the number of answers). Its point estimate is the posterior mean ``w_mean = E[w]``
(:meth:`credtorch.belief.belief.Belief.mean`, the weights the MBP generator and ``cred evaluate`` plan with).

- :meth:`RewardModel.reward` scores features ``[..., D]`` by ``w_mean . Phi``; :meth:`RewardModel.plan`
  returns the optimal route on a map under ``w_mean`` (exact value iteration unless another
  :class:`~credtorch.planning.base.Planner` is given), after checking the map weighs the same features.
- :func:`load_reward` reads a run folder (``run.json`` + ``belief_samples.npy`` of ``cred run``; a person's
  session folder is the same with ``"true_weights": null``) or an exported ``reward.json``.
- ``cred export --run DIR --out reward.json`` (:func:`register`) writes the exported form: a JSON record
  (feature names, mean, standard deviation, covariance, quantiles, number of answers, training map,
  planning model) and the samples as ``reward.samples.npz`` beside it, no pickles; the JSON names the
  samples file and its SHA-256, and :func:`load_reward` refuses a samples file that does not match.

Street features are in the training network's units (each map's ``meta["feature_scale"]``, see
:mod:`credtorch.envs.street`): the weights apply to a map's planning features, as the learner saw them.
Every file is read through :mod:`credtorch.safeio`.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from credtorch import safeio
from credtorch.core.users import check_weights
from credtorch.envs.maps import load_environment
from credtorch.envs.mdp import TabularMDP, planning_model
from credtorch.errors import CredError
from credtorch.planning import ValueIteration, rollout
from credtorch.planning.base import Planner
from credtorch.safeio import write_atomic
from credtorch.study.spec import read_run_config

#: ``"format"`` of an exported reward file.
FORMAT = "credtorch.reward/1"
#: Quantile levels an export records unless told otherwise (5 %, median, 95 %).
DEFAULT_QUANTILES = (0.05, 0.5, 0.95)
#: How far outside the unit ball a stored sample may lie (float rounding) before it is refused.
BALL_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class RewardModel:
    """A learned linear reward: belief samples of ``w`` and what they weigh.

    Fields:
        feature_names: ``D`` names, in the order of the weights (``TabularMDP.feature_names``).
        samples: ``[N, D]`` float64 belief samples, each in the unit ball.
        num_answers: answers the belief was learned from.
        train_map: the map the queries were asked on (a bundled name or the path given to ``cred run``),
            ``None`` if unknown.
        model: the planning model's name (:data:`credtorch.envs.mdp.MODELS`) the answers were given under;
            :meth:`plan` plans under it unless told otherwise.
        method: the query generator (``rr`` ... ``cred``), ``None`` if unknown.
        source: where it was loaded from, for messages.
    """

    feature_names: tuple[str, ...]
    samples: torch.Tensor
    num_answers: int = 0
    train_map: str | None = None
    model: str = "route-cost"
    method: str | None = None
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        names = tuple(self.feature_names)
        if not names or not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
            raise CredError(f"{self._where()}feature names must be distinct non-empty strings, got {list(names)}")
        object.__setattr__(self, "feature_names", names)
        object.__setattr__(self, "samples", check_samples(self.samples, len(names), self._where()))
        if isinstance(self.num_answers, bool) or not isinstance(self.num_answers, int) or self.num_answers < 0:
            raise CredError(f"{self._where()}the number of answers must be a non-negative integer, "
                            f"got {self.num_answers!r}")
        planning_model(self.model)  # an unknown model name is a CredError

    def _where(self) -> str:
        return f"{self.source}: " if self.source else ""

    # -- the belief ----------------------------------------------------------------------------------
    @property
    def dim(self) -> int:
        """``D``, the number of features."""
        return len(self.feature_names)

    @property
    def mean(self) -> torch.Tensor:
        """``w_mean = E[w]``, the mean of the samples (as ``Belief.mean``). Shape ``[D]``."""
        return self.samples.mean(0)

    @property
    def covariance(self) -> torch.Tensor:
        """The sample covariance of ``w`` (``N - 1`` in the denominator; ``N`` when ``N = 1``). ``[D, D]``."""
        return torch.cov(self.samples.T, correction=1 if self.samples.shape[0] > 1 else 0).reshape(self.dim, self.dim)

    @property
    def std(self) -> torch.Tensor:
        """Standard deviation of each weight, ``sqrt(diag(covariance))``. Shape ``[D]``."""
        return self.covariance.diagonal().clamp(min=0.0).sqrt()

    def quantiles(self, levels: Sequence[float] = DEFAULT_QUANTILES) -> torch.Tensor:
        """Per-weight quantiles of the samples (``torch.quantile``, linear interpolation). ``levels``
        ``[Q]`` in ``[0, 1]`` -> ``[Q, D]``."""
        q = torch.as_tensor(list(levels), dtype=torch.float64).reshape(-1)
        if q.numel() == 0 or not bool(((q >= 0) & (q <= 1)).all()):
            raise CredError(f"quantile levels must lie in [0, 1], got {list(levels)}")
        return torch.quantile(self.samples, q, dim=0)

    # -- scoring and planning ------------------------------------------------------------------------
    def reward(self, features: torch.Tensor) -> torch.Tensor:
        """``w_mean . Phi`` of features ``[..., D]`` (float64) -> ``[...]``."""
        f = self._features(features)
        return f @ self.mean

    def sample_rewards(self, features: torch.Tensor) -> torch.Tensor:
        """``w_n . Phi`` under every belief sample: features ``[..., D]`` -> ``[..., N]`` (the spread of
        the reward a route gets under the belief)."""
        f = self._features(features)
        return f @ self.samples.T

    def _features(self, features: Any) -> torch.Tensor:
        f = torch.as_tensor(features, dtype=torch.float64)
        if f.ndim == 0 or f.shape[-1] != self.dim:
            raise CredError(f"features must have shape [..., {self.dim}] ({', '.join(self.feature_names)}), "
                            f"got {list(f.shape)}")
        return f

    def check_features(self, mdp) -> None:
        """A :class:`CredError` unless ``mdp`` weighs the same features, in the same order."""
        names = tuple(mdp.feature_names)
        if names != self.feature_names:
            learned = f" on {self.train_map}" if self.train_map else ""
            raise CredError(f"map {mdp.name} has features ({', '.join(names)}), but the reward was learned"
                            f"{learned} over ({', '.join(self.feature_names)})")

    def weights_for(self, mdp) -> torch.Tensor:
        """``w_mean`` for planning on ``mdp`` (a :class:`~credtorch.envs.mdp.TabularMDP`), after
        :meth:`check_features`. Shape ``[D]`` float64."""
        self.check_features(mdp)
        return check_weights(self.mean, mdp.feature_dim)

    def as_mdp(self, map_: Any, model: str | None = None):
        """The :class:`~credtorch.envs.mdp.TabularMDP` of ``map_`` (a bundled map's name, a map file's
        path, an environment, or a ``TabularMDP``) under planning model ``model`` (default: the reward's
        own, :attr:`model`)."""
        if isinstance(map_, TabularMDP):
            mdp = map_
        elif isinstance(map_, (str, Path)):
            mdp = load_environment(map_).to_mdp()
        elif hasattr(map_, "to_mdp"):
            mdp = map_.to_mdp()
        else:
            raise TypeError(f"a map is a bundled map's name, a path, an environment or a TabularMDP, "
                            f"not {type(map_).__name__}")
        return mdp.with_model(self.model if model is None else model)

    def plan(self, map_: Any, planner=None, model: str | None = None):
        """The optimal route from the map's start under ``w_mean``: a :class:`~credtorch.core.types.Trajectory`.

        ``map_`` as in :meth:`as_mdp`; the map is planned under ``model`` (default: the reward's planning
        model). ``planner`` is any :class:`~credtorch.planning.base.Planner` (default: exact value
        iteration in float64, as ``cred plan``). The map must weigh the reward's features
        (:meth:`check_features`)."""
        mdp = self.as_mdp(map_, model)
        w = self.weights_for(mdp)
        if planner is None:
            planner = ValueIteration(torch.float64)
        elif not isinstance(planner, Planner):
            raise TypeError(f"planner must be a credtorch Planner, not {type(planner).__name__}")
        return rollout(planner.plan(mdp, w.view(1, -1))).trajectory(0, 0)

    # -- the exported form ---------------------------------------------------------------------------
    def to_record(self, levels: Sequence[float] = DEFAULT_QUANTILES) -> dict[str, Any]:
        """The JSON record of an export (without the samples file's name and hash, which
        :func:`export_files` adds)."""
        levels = [float(x) for x in levels]
        return {"format": FORMAT, "feature_names": list(self.feature_names), "mean": self.mean.tolist(),
                "std": self.std.tolist(), "covariance": self.covariance.tolist(),
                "quantiles": {"levels": levels, "values": self.quantiles(levels).tolist()},
                "num_answers": self.num_answers, "num_samples": int(self.samples.shape[0]),
                "train_map": self.train_map, "model": self.model, "method": self.method}

    def describe(self) -> list[str]:
        """One line per weight: name, mean, standard deviation and the 5-95 % interval."""
        q = self.quantiles((0.05, 0.95))
        return [f"{n:>12}: {m:+.3f} (sd {s:.3f}, 5-95 % [{lo:+.3f}, {hi:+.3f}])"
                for n, m, s, lo, hi in zip(self.feature_names, self.mean.tolist(), self.std.tolist(),
                                           q[0].tolist(), q[1].tolist())]


def check_samples(samples: Any, dim: int, where: str = "") -> torch.Tensor:
    """Belief samples as float64 ``[N, D]``: a real-valued array of ``N >= 1`` rows of ``dim`` finite
    numbers, each of norm at most ``1 + BALL_TOLERANCE`` (the belief lives in the unit ball)."""
    if isinstance(samples, np.ndarray):
        if samples.dtype.kind not in "fiu":
            raise CredError(f"{where}belief samples must be real numbers, got dtype {samples.dtype}")
        samples = torch.from_numpy(samples)
    if not isinstance(samples, torch.Tensor) or samples.is_complex() or samples.dtype == torch.bool:
        raise CredError(f"{where}belief samples must be a real [N, D] array")
    s = samples.to(torch.float64)
    if s.ndim != 2 or s.shape[0] < 1 or s.shape[1] != dim:
        raise CredError(f"{where}belief samples must have shape [N, {dim}] with N >= 1 (one weight per "
                        f"feature), got {list(s.shape)}")
    if not bool(torch.isfinite(s).all()):
        raise CredError(f"{where}belief samples must be finite numbers")
    norm = float(s.norm(dim=1).max())
    if norm > 1.0 + BALL_TOLERANCE:
        raise CredError(f"{where}belief samples must lie in the unit ball, one has norm {norm:.4g}")
    return s


# -- loading ---------------------------------------------------------------------------------------------
def load_reward(path: str | Path) -> RewardModel:
    """The learned reward at ``path``: a run folder, its ``run.json``, an exported reward file, or a folder
    holding one (``reward.json``). A folder with a ``run.json`` is read as a run even if it also holds an
    export. Everything it reads goes through :mod:`credtorch.safeio`; any problem is a one-line
    :class:`CredError`.

    Run folder: ``run.json`` (``{"config": {...}, "log": [...]}`` as ``cred run`` writes, or a person's
    session, ``"true_weights": null``) and ``belief_samples.npy`` ``[N, D]``. The feature names are the
    config's ``feature_names`` if it has them, else those of its ``train_map`` (loaded); the number of
    answers is the number of log records with an answer; the settings are read as every command reads
    them (:func:`credtorch.study.spec.read_run_config`: the planning model ``"undiscounted"`` for runs
    that name none)."""
    p = Path(path)
    if not p.exists():
        raise CredError(f"no such run folder or reward file: {p}")
    if p.is_dir():
        if (p / "run.json").is_file():
            return _load_run_folder(p)
        if (p / "reward.json").is_file():
            return _load_export(p / "reward.json", safeio.read_json(p / "reward.json", "reward file"))
        raise CredError(f"{p} is not a run folder (no run.json there) nor holds an exported reward.json")
    data = safeio.read_json(p, "reward file")
    if data.get("format") == FORMAT:
        return _load_export(p, data)
    if "config" in data and "log" in data:
        return _load_run_folder(p.parent, data, p)
    raise CredError(f"{p}: neither an exported reward (format {FORMAT!r}) nor a run.json "
                    f"(\"config\" and \"log\")")


def _load_run_folder(folder: Path, run: dict | None = None, run_file: Path | None = None) -> RewardModel:
    run_file = run_file or folder / "run.json"
    if run is None:
        run = safeio.read_json(run_file, "run.json")
    config, log = run.get("config"), run.get("log")
    if not isinstance(config, dict) or not isinstance(log, list):
        raise CredError(f"{run_file}: not a run record (needs a \"config\" object and a \"log\" list)")
    if not all(isinstance(rec, dict) for rec in log):
        raise CredError(f"{run_file}: every log record must be a JSON object")
    try:
        spec, extras = read_run_config(config)  # the settings checked as every command checks them
    except CredError as e:
        raise CredError(f"{run_file}: {e}") from None
    train_map, model = spec.train_map or None, spec.model
    names = extras.get("feature_names")
    if names is None:
        names = _train_map_features(train_map, run_file)
    elif not isinstance(names, list):
        raise CredError(f"{run_file}: \"feature_names\" must be a list of names")
    samples_file = folder / "belief_samples.npy"
    if not samples_file.is_file():
        raise CredError(f"{folder} is not a finished run folder (belief_samples.npy is missing)")
    samples = safeio.load_npy(samples_file)
    answers = sum(1 for rec in log if rec.get("answer") is not None)
    return RewardModel(tuple(names), check_samples(samples, len(names), f"{samples_file}: "), answers, train_map,
                       model, spec.method if "method" in config else None, source=str(folder))


def _train_map_features(train_map: str | None, run_file: Path) -> tuple[str, ...]:
    """The feature names of the run's training map (the map is loaded: one definition of its features)."""
    if not train_map:
        raise CredError(f"{run_file}: names neither its feature names nor its training map")
    try:
        return tuple(load_environment(train_map).to_mdp().feature_names)
    except CredError as e:
        raise CredError(f"{run_file}: cannot tell the feature names, its training map does not load ({e})") from None


def _load_export(path: Path, data: dict) -> RewardModel:
    names = data.get("feature_names")
    if not isinstance(names, list) or not names:
        raise CredError(f"{path}: \"feature_names\" must be a non-empty list of names")
    name = data.get("samples_file")
    if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
        raise CredError(f"{path}: \"samples_file\" must name a file beside it, got {name!r}")
    samples_path = path.parent / name
    if not samples_path.is_file():
        raise CredError(f"{path}: its samples file {name} is missing (it must lie beside the reward file)")
    digest = data.get("samples_sha256")
    if digest is not None and digest != _sha256(samples_path):
        raise CredError(f"{path}: {name} is not the samples file this reward was exported with (SHA-256 differs)")
    arrays = safeio.load_npz(samples_path, required=("samples",))
    num = data.get("num_answers", 0)
    model = data.get("model", "route-cost")
    train_map = data.get("train_map")
    method = data.get("method")
    if train_map is not None and not isinstance(train_map, str):
        raise CredError(f"{path}: \"train_map\" must be a map name or path, got {train_map!r}")
    if not isinstance(model, str):
        raise CredError(f"{path}: \"model\" must be a planning model's name, got {model!r}")
    reward = RewardModel(tuple(names), check_samples(arrays["samples"], len(names), f"{samples_path}: "), num,
                         train_map, model, method if isinstance(method, str) else None, source=str(path))
    mean = data.get("mean")
    if mean is not None:
        try:
            stated = torch.tensor(mean, dtype=torch.float64)
        except (TypeError, ValueError):
            raise CredError(f"{path}: \"mean\" must be a list of numbers") from None
        if stated.shape != reward.mean.shape or not torch.allclose(stated, reward.mean, rtol=0, atol=1e-9):
            raise CredError(f"{path}: its \"mean\" is not the mean of the samples in {name} (edited by hand?)")
    return reward


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# -- exporting -------------------------------------------------------------------------------------------
def samples_path_for(out: Path) -> Path:
    """The samples file beside an export: ``reward.json`` -> ``reward.samples.npz``."""
    return out.with_name(out.stem + ".samples.npz")


def export_files(reward: RewardModel, out: Path,
                 levels: Sequence[float] = DEFAULT_QUANTILES) -> tuple[str, bytes]:
    """What an export of ``reward`` to ``out`` writes: the JSON text of ``out`` and the bytes of the
    ``.npz`` beside it (``samples`` ``[N, D]`` float64, written by ``numpy.savez``, no object arrays)."""
    buf = io.BytesIO()
    np.savez(buf, samples=reward.samples.numpy())
    data = buf.getvalue()
    record = reward.to_record(levels)
    record["samples_file"] = samples_path_for(out).name
    record["samples_sha256"] = hashlib.sha256(data).hexdigest()
    return json.dumps(record, indent=1) + "\n", data


def cmd_export(args) -> int:
    """``cred export --run DIR --out reward.json [--force] [--quantiles Q ...]``."""

    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise CredError(f"--out must end in .json, got {out.name!r}")
    samples_out = samples_path_for(out)
    levels = list(DEFAULT_QUANTILES if args.quantiles is None else args.quantiles)
    if not levels or not all(0.0 <= q <= 1.0 for q in levels):
        raise CredError(f"--quantiles must lie in [0, 1], got {levels}")
    for p in (out, samples_out):
        if p.is_dir():
            raise CredError(f"{p} is a folder")
        if p.exists() and not args.force:
            raise CredError(f"{p} exists; pass --force to overwrite it")
    reward = load_reward(args.run)  # read everything before writing anything
    text, data = export_files(reward, out, levels)
    if out.parent.exists() and not out.parent.is_dir():
        raise CredError(f"{out.parent} is not a folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CredError(f"cannot create the folder {out.parent} ({e.strerror or e})") from None
    write_atomic(samples_out, data)  # samples first: reward.json never names a file not yet there
    write_atomic(out, text)
    print(f"wrote {out} and {samples_out}: {reward.num_answers} answers, {reward.samples.shape[0]} samples, "
          f"learned on {reward.train_map or 'an unknown map'} ({reward.model})")
    for line in reward.describe():
        print(line)
    return 0


def register(groups: dict) -> None:
    """Adds ``cred export`` to the top-level subcommands (:data:`credtorch.apps.cli.COMMAND_MODULES`)."""
    p = groups["cred"].add_parser(
        "export", help=groups["help"]["export"])
    p.add_argument("--run", required=True, help="a folder written by cred run or cred ask (or an exported "
                                                "reward.json)")
    p.add_argument("--out", required=True, help="the reward file (.json); the samples go to "
                                                "<name>.samples.npz beside it")
    p.add_argument("--quantiles", type=float, nargs="+", metavar="Q",
                   help="quantile levels in [0, 1] to record (default 0.05 0.5 0.95)")
    p.add_argument("--force", action="store_true", help="overwrite an existing export")
    p.set_defaults(func=cmd_export)
