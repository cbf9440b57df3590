"""credtorch.checkpoints: where the trained networks are found, and that a wheel carries them."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from credtorch.checkpoints import ENV_VAR, bundled_root, checkpoint_dir, checkpoint_root
from credtorch.errors import CredError

REPO = Path(__file__).resolve().parents[1]
#: every checkpoint folder the code loads by default
SHIPPED = ["graph_vae", "grid_vae", "meta_policy/gridworld", "meta_policy/street", "surrogate/grid_vae_latent",
           "surrogate/street_params", "surrogate/street_graph_vae_latent"]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != ENV_VAR}
    env.update(extra)
    return env


def test_the_environment_variable_wins(monkeypatch, tmp_path):
    monkeypatch.setenv(ENV_VAR, str(tmp_path))
    assert checkpoint_root() == tmp_path.resolve()
    assert checkpoint_dir("meta_policy", "street") == tmp_path.resolve() / "meta_policy" / "street"
    monkeypatch.setenv(ENV_VAR, "  ")  # blank: as if unset
    assert checkpoint_root() == bundled_root()


def test_a_missing_environment_folder_is_a_one_line_error_naming_the_variable(monkeypatch, tmp_path):
    missing = tmp_path / "nowhere"
    monkeypatch.setenv(ENV_VAR, str(missing))
    for call in (checkpoint_root, lambda: checkpoint_dir("grid_vae")):
        with pytest.raises(CredError, match=ENV_VAR) as e:
            call()
        assert "\n" not in str(e.value) and str(missing) in str(e.value)
    # the import-time constants use check=False: they point under the folder named, and the loader says so
    assert checkpoint_dir("grid_vae", check=False) == missing / "grid_vae"
    monkeypatch.setenv(ENV_VAR, str(REPO / "pyproject.toml"))  # a file is no folder either
    with pytest.raises(CredError, match=ENV_VAR):
        checkpoint_root()


def test_the_default_holds_every_shipped_checkpoint(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    root = checkpoint_root()
    assert root == bundled_root() and root.is_dir()
    for d in SHIPPED:
        assert (root / d / "config.json").is_file() and (root / d / "model.pt").is_file(), d
    if (REPO / "pyproject.toml").is_file() and Path(__import__("credtorch").__file__).resolve().parent == REPO / "credtorch":
        assert root == REPO / "checkpoints"  # editable install / source checkout: the repository's folder


def test_the_module_constants_come_from_the_resolver():
    from credtorch.nn.graph_vae import DEFAULT_CHECKPOINT as graph_vae
    from credtorch.nn.grid_vae import DEFAULT_CHECKPOINT as grid_vae
    from credtorch.nn.meta_policy import DEFAULT_CHECKPOINTS as meta_policy
    from credtorch.nn.surrogate import DEFAULT_CHECKPOINTS as surrogate

    assert [graph_vae, grid_vae, meta_policy, surrogate] == [
        checkpoint_dir(p, check=False) for p in ("graph_vae", "grid_vae", "meta_policy", "surrogate")]


def test_the_constants_read_the_variable_at_import_and_a_bad_one_fails_in_one_line(tmp_path):
    """A fresh interpreter: the constants follow CREDTORCH_CHECKPOINTS; cred with a missing folder exits 2
    with one line (importing never fails: cred's parser imports the constants)."""
    code = ("import credtorch.nn.graph_vae as a, credtorch.nn.grid_vae as b, credtorch.nn.meta_policy as c, "
            "credtorch.nn.surrogate as d; print(a.DEFAULT_CHECKPOINT, b.DEFAULT_CHECKPOINT, c.DEFAULT_CHECKPOINTS, "
            "d.DEFAULT_CHECKPOINTS)")
    out = subprocess.run([sys.executable, "-c", code], env=_env(**{ENV_VAR: str(tmp_path)}), cwd=tmp_path,
                         capture_output=True, text=True, check=True).stdout.split()
    root = tmp_path.resolve()
    assert out == [str(root / p) for p in ("graph_vae", "grid_vae", "meta_policy", "surrogate")]
    missing = tmp_path / "missing"
    r = subprocess.run([sys.executable, "-m", "credtorch.apps.cli", "plan", "--map", "arid_highlands", "--weights",
                        "-0.5,-0.2,-0.6,-0.3", "--planner", "learned"], env=_env(**{ENV_VAR: str(missing)}),
                       cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and str(missing / "meta_policy" / "gridworld") in r.stderr, r.stderr
    assert f"{ENV_VAR}={missing}" in r.stderr  # the line says where the path came from


def test_pyproject_lists_every_package():
    """The packages are listed by hand in pyproject.toml (find cannot map credtorch._checkpoints onto
    checkpoints/): a new sub-package of credtorch must be added there, or the wheel lacks it."""
    tomllib = pytest.importorskip("tomllib")
    if not (REPO / "pyproject.toml").is_file():
        pytest.skip("not a source checkout")
    tool = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert tool["package-dir"] == {"credtorch._checkpoints": "checkpoints"}
    on_disk = {".".join(p.relative_to(REPO).parts) for p in [REPO / "credtorch", *(REPO / "credtorch").rglob("*")]
               if p.is_dir() and p.name != "__pycache__" and any(f.is_file() for f in p.iterdir())}
    assert set(tool["packages"]) - {"credtorch._checkpoints"} == on_disk


def _source_copy(dest: Path) -> Path:
    """The files a build reads, copied away from the checkout (its build/ may hold stale files that a
    build in place would put into the wheel)."""
    dest.mkdir()
    for name in ("pyproject.toml", "README.md", "MANIFEST.in", "LICENSE", "setup.py", "setup.cfg"):
        if (REPO / name).is_file():
            shutil.copy2(REPO / name, dest / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("credtorch", "checkpoints"):
        shutil.copytree(REPO / name, dest / name, ignore=ignore)
    return dest


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    if not (REPO / "pyproject.toml").is_file() or not (REPO / "checkpoints").is_dir():
        pytest.skip("not a source checkout with checkpoints/")
    tmp = tmp_path_factory.mktemp("wheel")
    src = _source_copy(tmp / "src")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-qq", "--no-deps", "--no-build-isolation", str(src),
                        "-w", str(tmp / "dist")], cwd=tmp, capture_output=True, text=True)
    assert r.returncode == 0, f"pip wheel failed:\n{r.stderr[-3000:]}"
    (built,) = (tmp / "dist").glob("credtorch-*.whl")
    return built


def test_the_wheel_carries_every_checkpoint_file(wheel):
    with zipfile.ZipFile(wheel) as z:
        sizes = {i.filename: i.file_size for i in z.infolist()}
    shipped = [p for p in (REPO / "checkpoints").rglob("*") if p.is_file()]
    assert shipped
    for p in shipped:
        name = "credtorch/_checkpoints/" + p.relative_to(REPO / "checkpoints").as_posix()
        assert sizes.get(name) == p.stat().st_size, f"the wheel lacks {name}"
    for d in SHIPPED:
        assert f"credtorch/_checkpoints/{d}/config.json" in sizes
    assert "credtorch/checkpoints.py" in sizes and "credtorch/envs/maps/arid_highlands.json" in sizes
    assert not any(n.startswith("checkpoints/") for n in sizes), "no top-level checkpoints package"


def test_an_unpacked_wheel_finds_its_own_checkpoints(wheel, tmp_path):
    """The wheel's files on sys.path ahead of the editable install: the resolver and the loaders read
    credtorch/_checkpoints there."""
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    code = ("import credtorch; from credtorch.checkpoints import checkpoint_root; "
            "from credtorch.nn.grid_vae import load_grid_vae; load_grid_vae(); "
            "from credtorch.nn.meta_policy import DEFAULT_CHECKPOINTS; "
            "print(credtorch.__file__); print(checkpoint_root()); print(DEFAULT_CHECKPOINTS)")
    out = subprocess.run([sys.executable, "-c", code], env=_env(PYTHONPATH=str(site)), cwd=tmp_path,
                         capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[:3] == [str(site / "credtorch" / "__init__.py"), str(site / "credtorch" / "_checkpoints"),
                       str(site / "credtorch" / "_checkpoints" / "meta_policy")]
