"""credtorch.safeio: files a user hands us are read as data, never as code.

Every refusal test uses a real malicious pickle: an object whose ``__reduce__`` makes the unpickler call
``exec`` on code that writes a marker file. A positive control loads the same file unsafely and sees the
marker appear, so the payload is live and its absence after a refusal means the code never ran.
"""

import builtins
import json
import pickle

import numpy as np
import pytest
import torch

from credtorch.errors import CredError
from credtorch.safeio import load_checkpoint_dir, load_npy, load_npz, load_state_dict, read_json


class Payload:
    """Unpickling this runs ``exec`` on code that writes ``marker``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (builtins.exec, (f"open({self.marker!r}, 'w').write('code ran')",))


def refused(call, *args, **kwargs) -> str:
    """The message of the CredError ``call`` raises; it must be one line."""
    with pytest.raises(CredError) as e:
        call(*args, **kwargs)
    msg = str(e.value)
    assert "\n" not in msg and msg
    return msg


# -- state dicts -------------------------------------------------------------------------------------
def test_state_dict_round_trip(tmp_path):
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 2))
    torch.save(net.state_dict(), tmp_path / "model.pt")
    state = load_state_dict(tmp_path / "model.pt")
    assert set(state) == set(net.state_dict())
    for k, v in net.state_dict().items():
        assert torch.equal(state[k], v)
    fresh = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 2))
    fresh.load_state_dict(state)
    x = torch.randn(5, 3, generator=torch.Generator().manual_seed(0))
    assert torch.equal(fresh(x), net(x))


def test_checkpoint_with_pickled_code_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"weight": torch.zeros(2), "extra": Payload(marker)}, path)
    msg = refused(load_state_dict, path)
    assert "pickled code" in msg and "exec" in msg and str(path) in msg
    assert not marker.exists()
    # positive control: an unsafe load of the same file does run the payload
    torch.load(path, weights_only=False)
    assert marker.read_text() == "code ran"


def test_plain_pickle_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        pickle.dump({"w": Payload(marker)}, f, protocol=2)
    msg = refused(load_state_dict, path)
    assert "refused" in msg and not marker.exists()
    with open(path, "rb") as f:  # positive control
        pickle.load(f)
    assert marker.exists()


@pytest.mark.parametrize("content, message", [
    (b"", "cannot read"),
    (b"this is not a checkpoint at all" * 3, "corrupt"),
])
def test_corrupt_checkpoint_is_refused(tmp_path, content, message):
    path = tmp_path / "model.pt"
    path.write_bytes(content)
    assert message in refused(load_state_dict, path)


def test_truncated_checkpoint_is_refused(tmp_path):
    path = tmp_path / "model.pt"
    torch.save({"w": torch.arange(1000.0)}, path)
    path.write_bytes(path.read_bytes()[:300])
    assert str(path) in refused(load_state_dict, path)


def test_missing_file_and_folder(tmp_path):
    assert "no such state dict file" in refused(load_state_dict, tmp_path / "nope.pt")
    assert "not a file" in refused(load_state_dict, tmp_path)


@pytest.mark.parametrize("obj, message", [
    ([torch.zeros(1)], "not a state dict"),
    ({"w": torch.zeros(1), "step": 3}, "'step' is a int"),
    ({"state_dict": {"w": torch.zeros(1)}}, "'state_dict' is a dict"),
])
def test_not_a_flat_state_dict(tmp_path, obj, message):
    torch.save(obj, tmp_path / "x.pt")
    assert message in refused(load_state_dict, tmp_path / "x.pt")


# -- numpy -------------------------------------------------------------------------------------------
def test_npy_and_npz_round_trip(tmp_path):
    a = np.arange(12, dtype=np.float64).reshape(3, 4)
    np.save(tmp_path / "a.npy", a)
    assert np.array_equal(load_npy(tmp_path / "a.npy"), a)
    np.savez(tmp_path / "b.npz", samples=a, n=np.int64(3))
    got = load_npz(tmp_path / "b.npz", required=("samples",))
    assert set(got) == {"samples", "n"} and np.array_equal(got["samples"], a) and int(got["n"]) == 3


def test_npy_object_array_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "samples.npy"
    np.save(path, np.array([Payload(marker), 1.0], dtype=object))  # np.save pickles object arrays
    msg = refused(load_npy, path)
    assert "pickled data" in msg and not marker.exists()
    np.load(path, allow_pickle=True)  # positive control
    assert marker.exists()


def test_pickle_named_npy_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "samples.npy"
    with open(path, "wb") as f:
        pickle.dump(Payload(marker), f)
    assert "pickled data" in refused(load_npy, path)
    assert not marker.exists()


def test_npz_object_array_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "r.npz"
    np.savez(path, samples=np.zeros((2, 3)), evil=np.array([Payload(marker)], dtype=object))
    assert "pickled data" in refused(load_npz, path)
    assert not marker.exists()
    np.load(path, allow_pickle=True)["evil"]  # positive control
    assert marker.exists()


def test_npz_refusals(tmp_path):
    np.save(tmp_path / "a.npy", np.zeros(3))
    assert "not an .npz archive" in refused(load_npz, tmp_path / "a.npy")
    np.savez(tmp_path / "b.npz", other=np.zeros(3))
    assert "no array 'samples'" in refused(load_npz, tmp_path / "b.npz", required=("samples",))
    assert "an .npz archive" in refused(load_npy, tmp_path / "b.npz")
    (tmp_path / "c.npz").write_bytes(b"PK\x03\x04 broken zip")
    assert "cannot read" in refused(load_npz, tmp_path / "c.npz")
    assert "no such" in refused(load_npz, tmp_path / "d.npz")
    assert "no such" in refused(load_npy, tmp_path / "d.npy")


# -- JSON --------------------------------------------------------------------------------------------
def test_read_json(tmp_path):
    (tmp_path / "ok.json").write_text(json.dumps({"a": [1, 2]}))
    assert read_json(tmp_path / "ok.json") == {"a": [1, 2]}
    (tmp_path / "list.json").write_text("[1, 2]")
    assert read_json(tmp_path / "list.json", expect=list) == [1, 2]
    assert "expected a JSON object" in refused(read_json, tmp_path / "list.json")
    (tmp_path / "bad.json").write_text('{"a": ')
    assert "not valid JSON" in refused(read_json, tmp_path / "bad.json")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00\x81")
    assert "not a text file" in refused(read_json, tmp_path / "bin.json")
    assert "no such config: " in refused(read_json, tmp_path / "none.json", "config")


# -- checkpoint folders ------------------------------------------------------------------------------
def _checkpoint(folder, config, name="model.pt", obj=None):
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps(config))
    torch.save(obj if obj is not None else {"w": torch.ones(2)}, folder / name)
    return folder


def test_checkpoint_dir(tmp_path):
    config, state = load_checkpoint_dir(_checkpoint(tmp_path / "a", {"format": "x", "model": {"h": 3}}))
    assert config == {"format": "x", "model": {"h": 3}} and torch.equal(state["w"], torch.ones(2))
    config, state = load_checkpoint_dir(_checkpoint(tmp_path / "b", {"model_file": "weights.pt"}, "weights.pt"))
    assert config["model_file"] == "weights.pt" and set(state) == {"w"}


def test_checkpoint_dir_refusals(tmp_path):
    marker = tmp_path / "pwned"
    evil = _checkpoint(tmp_path / "evil", {}, obj={"w": torch.ones(1), "x": Payload(marker)})
    assert "pickled code" in refused(load_checkpoint_dir, evil)
    assert not marker.exists()
    outside = _checkpoint(tmp_path / "outside", {"model_file": "../evil/model.pt"})
    assert "file name inside the checkpoint folder" in refused(load_checkpoint_dir, outside)
    missing = _checkpoint(tmp_path / "missing", {"model_file": "other.pt"})
    assert "other.pt is missing" in refused(load_checkpoint_dir, missing)
    assert "no such checkpoint folder" in refused(load_checkpoint_dir, tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    assert "no config.json" in refused(load_checkpoint_dir, tmp_path / "empty")
    assert "not a checkpoint folder" in refused(load_checkpoint_dir, evil / "model.pt")


def test_the_shipped_grid_vae_checkpoint_loads():
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "checkpoints" / "grid_vae"
    if not (folder / "config.json").is_file():
        pytest.skip("no shipped grid VAE checkpoint in this checkout")
    config, state = load_checkpoint_dir(folder)
    from credtorch.nn.grid_vae import GridVAE, GridVAEConfig

    GridVAE(GridVAEConfig.from_dict(config["model"])).load_state_dict(state)


# -- written files follow the umask --------------------------------------------------------------------
@pytest.fixture
def umask():
    """Set the process umask for one test; the old one comes back afterwards."""
    import os

    old = os.umask(0o022)
    os.umask(old)
    yield os.umask
    os.umask(old)


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_writes_get_the_mode_open_gives(tmp_path, umask, mask, mode):
    """write_atomic (results.json, run.json, cred export's files) and cred maps build's GraphML get
    0o666 less the umask, as a file made by open() does, not mkstemp's 0o600."""
    import networkx as nx

    from credtorch.apps.output import _write_json
    from credtorch.safeio import current_umask, write_atomic
    from credtorch.apps.maps_build import write_graphml

    umask(mask)
    assert current_umask() == mask
    (tmp_path / "by_open.txt").write_text("x")
    write_atomic(tmp_path / "text.txt", "x")
    write_atomic(tmp_path / "bytes.bin", b"x")
    _write_json(tmp_path / "results.json", {"a": 1})
    G = nx.MultiDiGraph(crs="epsg:4326")
    G.add_node(1, x=0.0, y=0.0)
    G.add_node(2, x=0.001, y=0.0)
    G.add_edge(1, 2, length=100.0)
    write_graphml(G, tmp_path / "map.graphml")
    assert (tmp_path / "by_open.txt").stat().st_mode & 0o777 == mode
    for name in ("text.txt", "bytes.bin", "results.json", "map.graphml"):
        assert (tmp_path / name).stat().st_mode & 0o777 == mode, name
    assert current_umask() == mask  # reading it changed nothing
    assert sorted(p.name for p in tmp_path.iterdir()) == ["by_open.txt", "bytes.bin", "map.graphml",
                                                           "results.json", "text.txt"]  # no temporary left


def test_current_umask_without_proc(monkeypatch, umask):
    """Where /proc/self/status cannot be read, the umask is read by setting it back at once."""
    import builtins as b

    from credtorch import safeio

    real_open = b.open

    def no_proc(file, *args, **kwargs):
        if str(file).startswith("/proc/"):
            raise FileNotFoundError(file)
        return real_open(file, *args, **kwargs)

    umask(0o027)
    monkeypatch.setattr(b, "open", no_proc)
    assert safeio.current_umask() == 0o027
    assert safeio.current_umask() == 0o027
