"""Reading files a user hands us, without ever running code from them.

A checkpoint, a belief-sample file or an exported reward may come from anywhere, and Python's pickle runs
whatever a file tells it to (an object's ``__reduce__`` names any callable and its arguments). So every
file that crosses the library's boundary is read here, in formats that hold data only:

- :func:`load_state_dict`: ``torch.load(..., weights_only=True)`` (PyTorch's restricted unpickler, which
  rebuilds tensors and plain containers and refuses every other global), then checked to be a flat mapping
  ``name -> Tensor``;
- :func:`load_npy` and :func:`load_npz`: ``numpy.load(..., allow_pickle=False)``, which refuses object
  arrays (the only numpy arrays that are pickles); arrays whose dtype holds objects are refused too;
- :func:`read_json`: JSON, the format of every config and record;
- :func:`load_checkpoint_dir`: a checkpoint folder, ``config.json`` plus the state dict it names (the
  layout of ``checkpoints/grid_vae/`` and of the meta-policy checkpoints).

Every failure a user can cause (a missing file, a corrupt one, one holding pickled code) is a
:class:`~credtorch.errors.CredError` whose message is one line naming the file; the CLI prints it and
exits with status 2. Nothing here writes.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import threading
import warnings
import zipfile
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from credtorch.errors import CredError, reason

#: The model file of a checkpoint folder when ``config.json`` names none.
DEFAULT_MODEL_FILE = "model.pt"
#: Keys of ``config.json`` that may name the model file (a plain file name inside the folder).
MODEL_FILE_KEYS = ("model_file", "weights_file")


class JsonConfig:
    """Mixin of the networks' frozen config dataclasses (the ``model`` section of a ``config.json``):
    :meth:`to_dict` gives JSON-ready fields (tuples as lists), :meth:`from_dict` is its inverse (lists back
    to tuples; an unknown key is an error, so a config of another version is not half read)."""

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]):
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown {cls.__name__} fields: {sorted(unknown)}")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})


def _one_line(text: str, limit: int = 200) -> str:
    """``text`` on one line (ANSI escapes dropped, whitespace collapsed), at most ``limit`` characters."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(text))
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _existing_file(path: str | Path, what: str) -> Path:
    """``path`` as a :class:`Path` if it is an existing file, else a :class:`CredError`."""
    p = Path(path)
    if not p.exists():
        raise CredError(f"no such {what}: {p}")
    if not p.is_file():
        raise CredError(f"{p} is not a file (expected a {what})")
    return p


# -- JSON --------------------------------------------------------------------------------------------
def read_json(path: str | Path, what: str = "JSON file", expect: type | None = dict) -> Any:
    """The parsed JSON of ``path``; ``expect`` (default ``dict``: a JSON object) is the required type of
    the top level, ``None`` for any. A missing file, bytes that are not UTF-8 JSON, or another top-level
    type is a one-line :class:`CredError`."""
    p = _existing_file(path, what)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise CredError(f"{p}: not a text file (expected a {what})") from None
    except json.JSONDecodeError as e:
        raise CredError(f"{p}: not valid JSON ({_one_line(e)})") from None
    except OSError as e:
        raise CredError(f"{p}: cannot read ({_one_line(e.strerror or e)})") from None
    if expect is not None and not isinstance(data, expect):
        kind = {dict: "a JSON object", list: "a JSON list"}.get(expect, expect.__name__)
        raise CredError(f"{p}: expected {kind} at the top level, got {type(data).__name__}")
    return data


# -- torch state dicts -------------------------------------------------------------------------------
def load_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """A state dict ``{name: Tensor}`` from a file written by ``torch.save(module.state_dict(), path)``.

    Read with ``torch.load(path, map_location="cpu", weights_only=True)``: PyTorch's weights-only unpickler
    rebuilds tensors and plain containers and refuses any other global, so a file whose pickle names code
    (``os.system``, ``exec``, a class of its own) is refused before anything of it runs. Refused with a
    one-line :class:`CredError`: a missing file, a corrupt or foreign file, pickled code or objects, and a
    file that loads but is not a flat mapping of string names to tensors (a whole pickled module, a
    Lightning checkpoint: save ``module.state_dict()`` instead).
    """
    p = _existing_file(path, "state dict file")
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols of foreign files
            warnings.simplefilter("ignore")
            state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises UnpicklingError, RuntimeError, EOFError, ... for bad files
        raise CredError(_refusal(p, e)) from None
    if not isinstance(state, Mapping):
        raise CredError(f"{p}: not a state dict (a {type(state).__name__}, expected a mapping of names to "
                        f"tensors, as torch.save(module.state_dict()) writes)")
    bad = [k for k, v in state.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        k = bad[0]
        raise CredError(f"{p}: not a flat state dict: entry {k!r} is a {type(state[k]).__name__}, not a tensor "
                        f"(save module.state_dict())")
    return dict(state)


def _refusal(path: Path, error: BaseException) -> str:
    """The one-line message for a file ``torch.load(weights_only=True)`` would not read."""
    text = _one_line(str(error), limit=10_000)
    found = re.search(r"Unsupported global: GLOBAL ([\w.]+)", text)
    if found:
        return (f"{path}: refused: the file holds pickled code or objects ({found.group(1)}); only tensors "
                f"are read (torch.load weights_only=True), nothing of it was run")
    if type(error).__name__ == "UnpicklingError":
        reason = re.search(r"WeightsUnpickler error: (.*?)(?: Check the documentation|$)", text)
        detail = reason.group(1).strip() if reason else type(error).__name__
        return (f"{path}: refused: corrupt, or a pickle that the weights-only reader cannot read safely "
                f"({_one_line(detail, 80)}); nothing of it was run")
    return f"{path}: cannot read the weights: corrupt or not a torch file ({type(error).__name__}: {_one_line(text, 120)})"


# -- numpy arrays ------------------------------------------------------------------------------------
def _check_array(path: Path, name: str, arr: Any) -> np.ndarray:
    if not isinstance(arr, np.ndarray):
        raise CredError(f"{path}: {name} is not an array")
    if arr.dtype.hasobject:
        raise CredError(f"{path}: refused: {name} holds Python objects (pickled data); only numeric arrays are read")
    return arr


def _numpy_refusal(path: Path, error: BaseException, what: str) -> str:
    text = _one_line(str(error))
    if "object arrays" in text.lower():
        return (f"{path}: refused: the file holds pickled data (object arrays); only numeric arrays are read "
                f"(numpy allow_pickle=False), nothing of it was run")
    if "pickle" in text.lower():
        return (f"{path}: refused: the file is pickled data, not a numpy array file; only numeric arrays are "
                f"read (numpy allow_pickle=False), nothing of it was run")
    return f"{path}: cannot read the {what}: corrupt or not a numpy file ({type(error).__name__}: {text})"


def load_npy(path: str | Path) -> np.ndarray:
    """One array from a ``.npy`` file (``numpy.save``), read with ``allow_pickle=False``.

    Refused with a one-line :class:`CredError`: a missing or corrupt file, an object array or any pickle
    (loading one would run code), and an ``.npz`` archive (use :func:`load_npz`)."""
    p = _existing_file(path, ".npy array file")
    try:
        arr = np.load(p, allow_pickle=False)
    except Exception as e:  # ValueError for pickles, OSError / EOFError for truncated files
        raise CredError(_numpy_refusal(p, e, "array")) from None
    if isinstance(arr, np.lib.npyio.NpzFile):
        arr.close()
        raise CredError(f"{p}: an .npz archive, not a single .npy array")
    return _check_array(p, "the array", arr)


def load_npz(path: str | Path, required: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` archive (``numpy.savez``) as ``{name: array}``, read with
    ``allow_pickle=False``; ``required`` names arrays that must be there.

    Refused with a one-line :class:`CredError`: a missing or corrupt file, a file that is not an archive,
    any object array (a pickle: loading it would run code), a missing required array."""
    p = _existing_file(path, ".npz archive")
    try:
        archive = np.load(p, allow_pickle=False)
    except Exception as e:
        raise CredError(_numpy_refusal(p, e, "archive")) from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise CredError(f"{p}: not an .npz archive (a single array: use a .npy reader)")
    out: dict[str, np.ndarray] = {}
    try:
        with archive:
            for name in archive.files:
                try:
                    out[name] = _check_array(p, f"array {name!r}", archive[name])
                except CredError:
                    raise
                except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
                    raise CredError(_numpy_refusal(p, e, f"array {name!r}")) from None
    except (zipfile.BadZipFile, OSError) as e:
        raise CredError(_numpy_refusal(p, e, "archive")) from None
    missing = [k for k in required if k not in out]
    if missing:
        raise CredError(f"{p}: no array {missing[0]!r} in the archive (it holds {', '.join(out) or 'nothing'})")
    return out


# -- checkpoint folders ------------------------------------------------------------------------------
def load_checkpoint_dir(directory: str | Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """``(config, state_dict)`` of a checkpoint folder: ``config.json`` (a JSON object) and the state dict
    in the file it names under ``"model_file"`` (or ``"weights_file"``), else ``model.pt``.

    The named file must be a plain file name inside the folder (no path separators, no ``..``): a
    checkpoint cannot make us read files elsewhere. The state dict is read by :func:`load_state_dict`.
    Any problem is a one-line :class:`CredError`."""
    d = Path(directory)
    if not d.exists():
        raise CredError(f"no such checkpoint folder: {d}")
    if not d.is_dir():
        raise CredError(f"{d} is not a checkpoint folder (expected a folder with config.json and {DEFAULT_MODEL_FILE})")
    if not (d / "config.json").is_file():
        raise CredError(f"{d}: not a checkpoint folder (no config.json there)")
    config = read_json(d / "config.json", "checkpoint config")
    name: Any = DEFAULT_MODEL_FILE
    for key in MODEL_FILE_KEYS:
        if key in config:
            name = config[key]
            if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
                raise CredError(f"{d / 'config.json'}: {key} must be a file name inside the checkpoint folder, "
                                f"got {name!r}")
            break
    weights = d / name
    if not weights.is_file():
        raise CredError(f"{d}: the model file {name} is missing")
    return config, load_state_dict(weights)


def save_network(net: torch.nn.Module, directory: str | Path, fmt: str, extra: dict[str, Any] | None = None) -> Path:
    """Write a shipped network's checkpoint folder: ``model.pt`` (its state dict, detached CPU copies, read
    back by :func:`load_state_dict`) and ``config.json`` ``{"format": fmt, "model": net.config.to_dict(),
    **extra}``; the counterpart of :func:`load_network`."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    torch.save({k: v.detach().cpu().clone() for k, v in net.state_dict().items()}, d / DEFAULT_MODEL_FILE)
    meta = {"format": fmt, "model": net.config.to_dict(), **(extra or {})}
    (d / "config.json").write_text(json.dumps(meta, indent=1) + "\n")
    return d


def read_network_config(directory: str | Path, fmt: str, what: str, hint: str = "") -> dict:
    """The parsed ``config.json`` of a checkpoint folder of format ``fmt`` (a JSON object with
    ``"format": fmt`` and a ``"model"`` object); anything else is a one-line :class:`CredError`."""
    d = Path(directory)
    path = d / "config.json"
    if not path.is_file():
        where = os.environ.get("CREDTORCH_CHECKPOINTS", "").strip()
        via = f" (CREDTORCH_CHECKPOINTS={where} has none)" if where else ""
        raise CredError(f"{what} checkpoint {d}: no config.json there{via}" + (f" ({hint})" if hint else ""))
    meta = read_json(path, f"{what} config")
    if meta.get("format") != fmt or not isinstance(meta.get("model"), dict):
        raise CredError(f"{path}: not a {what} checkpoint (expected format {fmt!r} and a 'model' object)")
    return meta


def load_network(directory: str | Path, fmt: str, what: str, from_dict, build, hint: str = "") -> tuple[Any, dict]:
    """``(network in eval mode, config.json)`` of a checkpoint folder of format ``fmt``: the one loader of
    every network credtorch ships (grid VAE, graph VAE, meta-policy, planner surrogate).

    ``config.json`` is read by :func:`read_network_config`; its ``"model"`` object is turned by
    ``from_dict`` into the network's config (``TypeError``/``ValueError`` for a bad one); ``build``
    makes the network from it (under ``torch.random.fork_rng``, so the layers' random initialisation does
    not move the global generator); ``model.pt`` is read by :func:`load_state_dict` (weights only) and must
    fit. ``what`` names the network in messages, ``hint`` says how to make a checkpoint. Every problem is a
    one-line :class:`CredError`.
    """

    d = Path(directory)
    meta = read_network_config(d, fmt, what, hint)
    try:
        config = from_dict(meta["model"])
    except (TypeError, ValueError, KeyError) as e:
        raise CredError(f"{d / 'config.json'}: bad model config ({reason(e)})") from None
    weights = d / DEFAULT_MODEL_FILE
    if not weights.is_file():
        raise CredError(f"{what} checkpoint {d}: no {DEFAULT_MODEL_FILE} there")
    state = load_state_dict(weights)
    with torch.random.fork_rng(devices=[]):
        net = build(config)
    try:
        net.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError, KeyError) as e:
        raise CredError(f"{weights}: weights do not fit the config in config.json ({reason(e)})") from None
    return net.eval(), meta


def state_sha256(module: torch.nn.Module) -> str:
    """SHA-256 of a module's state dict (names and raw tensor bytes, in name order): what identifies a
    decoder a design space or a surrogate depends on."""
    h = hashlib.sha256()
    for k, v in sorted(module.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process's umask, read without changing it where the platform tells (``Umask:`` of
    ``/proc/self/status`` on Linux); elsewhere set and restored at once under a lock (``os.umask`` can only
    be read by setting it)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


def write_atomic(path, text: str | bytes) -> None:
    """``text`` (UTF-8) or bytes to ``path`` so that a crash at any moment leaves the old file or the new one, never half of
    one: a temporary file in the same folder, flushed and fsynced, then ``os.replace``. The file gets the mode
    ``open()`` would give a new one (``0o666`` less the umask), not ``mkstemp``'s ``0o600``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") if isinstance(text, bytes) else os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    fsync_folder(path.parent)  # the rename itself survives a power cut once the folder is synced


def fsync_folder(folder) -> None:
    """fsync a folder, so that a rename or a new file in it survives a power cut (a no-op where the
    platform cannot open folders)."""
    try:
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - not on every platform
        return
    try:
        os.fsync(dfd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(dfd)
