"""Runs must not depend on the CPU's vector kernels: the same run under ATen's portable kernels
(``ATEN_CPU_CAPABILITY=default``) and under this CPU's native ones (AVX2 / AVX-512) shows the same queries.

Before the fixes a CRED street run diverged at its first or second query: BO's next point and the GP's
inputs moved with the last bits of float64 kernels, and the grid VAE decoded in float32.
"""

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.numerics  # results could turn on the CPU's kernels


def _run(tmp_path, name, env_extra, train_map, weights, test_map):
    out = tmp_path / name
    env = {k: v for k, v in os.environ.items() if k != "ATEN_CPU_CAPABILITY"}
    env.update(env_extra)
    subprocess.run([sys.executable, "-m", "credtorch.apps.cli", "run", "--map", train_map, "--method", "cred",
                    "--true-weights", weights, "--iterations", "3", "--quiet", "--out", str(out),
                    "--test-map", test_map], check=True, env=env, capture_output=True)
    return json.loads((out / "run.json").read_text())["log"]


@pytest.mark.slow
@pytest.mark.parametrize("train_map, weights, test_map", [
    ("street_3x3", "-0.2,-0.8,-0.5", "helsinki"),
    ("arid_highlands", "-0.2,-0.8,-0.5,0.1", "crossroads_pass"),
])
def test_cred_run_is_the_same_on_portable_and_native_kernels(tmp_path, train_map, weights, test_map):
    a = _run(tmp_path, "default", {"ATEN_CPU_CAPABILITY": "default"}, train_map, weights, test_map)
    b = _run(tmp_path, "native", {}, train_map, weights, test_map)
    assert len(a) == len(b) == 4
    for ra, rb in zip(a, b):
        assert ra["env"] == rb["env"]  # the same designed environment
        if ra["info_gain"] is not None:
            assert ra["info_gain"] == pytest.approx(rb["info_gain"], abs=1e-12)
        assert ra["entropy"] == pytest.approx(rb["entropy"], abs=1e-9)
        for m, va in ra["metrics"].items():
            for k, x in va.items():
                assert x == pytest.approx(rb["metrics"][m][k], abs=1e-9), (m, k)
