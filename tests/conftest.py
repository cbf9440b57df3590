import numpy as np
import pytest
import torch

from credtorch.envs import GridWorld

# Small tensor operations run fastest on one thread, and OpenMP threads that spin while another process
# holds the second core slow them down by 10-40x. The CLI makes the same choice (see credtorch.apps.cli).
torch.set_num_threads(1)
# and, as the CLI does, keep freed memory in the process (credtorch/study/allocator.py: fewer page faults)
from credtorch.study.allocator import keep_freed_memory  # noqa: E402

keep_freed_memory()


@pytest.fixture
def tiny_grid() -> GridWorld:
    """A 3 x 3 map with all four terrains; start top-left, goal bottom-right."""
    terrain = np.array([[0, 1, 2], [3, 2, 1], [0, 3, 0]])
    return GridWorld("tiny", terrain, (0, 0), (2, 2))


def ball_weights(n: int, d: int, seed: int, sign: float | None = None) -> torch.Tensor:
    """``n`` weight vectors uniform in the unit ball (all components of one sign if ``sign`` is given)."""
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(n, d, generator=g, dtype=torch.float64)
    w = w / w.norm(dim=1, keepdim=True) * torch.rand(n, 1, generator=g, dtype=torch.float64) ** (1 / d)
    if sign is not None:
        w = sign * w.abs()
    return w


def load_script(path: str):
    """A script of the repository (``evaluate/...`` or ``train/...``, relative to its root) loaded as a module,
    once per session (registered in ``sys.modules`` before it runs: a dataclass looks its module up)."""
    import importlib.util
    import sys
    from pathlib import Path

    name = "script_" + path.replace("/", "_").removesuffix(".py")
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


@pytest.fixture(scope="session")
def script():
    """:func:`load_script` as a fixture: ``script("evaluate/test_maps/more_maps.py")``."""
    return load_script
