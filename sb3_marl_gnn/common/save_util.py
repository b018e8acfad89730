"""Safe model files in Stable-Baselines3's zip layout (docs/design.md, "Safe loading").

A model file is a zip archive with the same members as SB3's ``save_to_zip_file``:

==============================  ===========================================================
member                          content
==============================  ===========================================================
``data``                        UTF-8 JSON object of plain data (class parameters)
``<name>.pth``                  one ``torch.save``'d state dict per entry of ``state_dicts``
``pytorch_variables.pth``       optional ``torch.save``'d dict of extra tensors
``_stable_baselines3_version``  SB3 version string that wrote the file
``system_info.txt``             human-readable system info (never parsed)
==============================  ===========================================================

Unlike SB3, :func:`load_zip` never runs code from the file unless the caller opts in with
``allow_pickle=True``:

- ``data`` is parsed with :func:`json.loads` only. SB3 stores objects it cannot turn into JSON as
  cloudpickled base64 blobs (dicts with a ``":serialized:"`` key); those are refused.
- ``.pth`` members are read with ``torch.load(..., weights_only=True)``, whose restricted unpickler
  only rebuilds tensors and plain containers; a member it refuses is refused here too.

So everything a model needs must be stored as plain data: the policy class as its alias string
(``"GnnCriticPolicy"``; the algorithm maps it back), gymnasium spaces with :func:`space_to_data`,
learning-rate schedules with :func:`schedule_to_data`.
"""

from __future__ import annotations

import io
import json
import math
import os
import pathlib
import tempfile
import warnings
import zipfile
import zlib
from collections.abc import Callable, Mapping
from pickle import UnpicklingError  # only the exception class: nothing here unpickles by default
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3 as sb3
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule, get_system_info

__all__ = [
    "load_zip",
    "save_zip",
    "schedule_from_data",
    "schedule_to_data",
    "space_from_data",
    "space_to_data",
    "to_plain_data",
]

PathLike = str | os.PathLike

#: Key SB3 uses for cloudpickled entries of the ``data`` JSON.
SERIALIZED_KEY = ":serialized:"

_PICKLE_RISK = (
    "Unpickling can execute arbitrary code, so a model file from an untrusted source could take over "
    "this machine. If (and only if) you trust this file, pass allow_pickle=True to load it with "
    "Stable-Baselines3's own loaders"
)

# Numeric dtypes a Box / Discrete / MultiDiscrete / MultiBinary may use. Object and string dtypes are
# refused: they are never valid for a space and could smuggle in arbitrary Python objects.
_NUMERIC_KINDS = "biuf"


# ----------------------------------------------------------------------------------------------------
# Plain-data conversion
# ----------------------------------------------------------------------------------------------------


def _float_to_data(x: float) -> float | str:
    """JSON has no inf/nan literals (Python writes non-standard ``Infinity``), so encode them as text."""
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


def _float_from_data(x: Any, where: str) -> float:
    if isinstance(x, str):
        if x in ("inf", "-inf", "nan"):
            return float(x)
        raise ValueError(f"{where}: expected a number or 'inf'/'-inf'/'nan', got {x!r}")
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ValueError(f"{where}: expected a number, got {type(x).__name__}")
    return float(x)


def _array_to_data(arr: np.ndarray) -> Any:
    """Nested lists of the array's values, with non-finite floats as strings."""
    if arr.dtype.kind == "f":
        flat = [_float_to_data(float(v)) for v in arr.reshape(-1)]
        return np.array(flat, dtype=object).reshape(arr.shape).tolist()
    return arr.tolist()


def _array_from_data(values: Any, dtype: np.dtype, shape: tuple[int, ...], where: str) -> np.ndarray:
    def convert(v: Any) -> Any:
        if isinstance(v, list):
            return [convert(u) for u in v]
        return _float_from_data(v, where) if dtype.kind == "f" else v

    try:
        arr = np.asarray(convert(values), dtype=dtype)
    except (TypeError, ValueError, OverflowError) as e:
        raise ValueError(f"{where}: cannot read values as {dtype}: {e}") from e
    if arr.shape != shape:
        raise ValueError(f"{where}: expected shape {shape}, got {arr.shape}")
    return arr


def _dtype_from_data(name: Any, where: str) -> np.dtype:
    if not isinstance(name, str):
        raise ValueError(f"{where}: dtype must be a string, got {type(name).__name__}")
    try:
        dtype = np.dtype(name)
    except TypeError as e:
        raise ValueError(f"{where}: unknown dtype {name!r}") from e
    if dtype.kind not in _NUMERIC_KINDS:
        raise ValueError(f"{where}: dtype {name!r} is not a numeric dtype")
    return dtype


def _shape_from_data(shape: Any, where: str) -> tuple[int, ...]:
    if not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise ValueError(f"{where}: shape must be a list of non-negative ints, got {shape!r}")
    return tuple(shape)


def to_plain_data(obj: Any, where: str = "data") -> Any:
    """Convert ``obj`` to JSON-safe plain data, or raise.

    numpy scalars become Python numbers, numpy arrays nested lists, tuples lists; dicts must have
    string keys (JSON would silently turn ``1`` into ``"1"``). Floats keep Python's JSON handling of
    inf/nan (written as ``Infinity``/``NaN``, which :func:`json.loads` reads back).

    :param obj: the value to convert.
    :param where: how to name ``obj`` in error messages (e.g. ``"data['policy_kwargs']"``).
    :raises ValueError: naming the offending key when something is not plain data.
    """
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, np.generic):
        if obj.dtype.kind in _NUMERIC_KINDS:
            return obj.item()
        raise ValueError(f"{where}: numpy scalar of dtype {obj.dtype} is not plain data")
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in _NUMERIC_KINDS:
            raise ValueError(f"{where}: numpy array of dtype {obj.dtype} is not plain data")
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [to_plain_data(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, Mapping):
        out = {}
        for key, value in obj.items():
            if not isinstance(key, str):
                raise ValueError(f"{where}: key {key!r} is a {type(key).__name__}; JSON keys must be str")
            if key == SERIALIZED_KEY:
                raise ValueError(f"{where}: key {SERIALIZED_KEY!r} is reserved for SB3's pickled entries")
            out[key] = to_plain_data(value, f"{where}[{key!r}]")
        return out
    hint = ""
    if isinstance(obj, gym.Space):
        hint = " (convert spaces with space_to_data)"
    elif callable(obj):
        hint = " (convert schedules with schedule_to_data, classes to their alias string)"
    raise ValueError(f"{where}: object of type {type(obj).__name__} is not JSON-serialisable{hint}")


# ----------------------------------------------------------------------------------------------------
# Spaces
# ----------------------------------------------------------------------------------------------------


def space_to_data(space: gym.Space) -> dict[str, Any]:
    """Plain-data (JSON-safe) description of a gymnasium space.

    Supports ``Box`` (``low``/``high`` as nested lists with ``"inf"``/``"-inf"`` strings, ``shape``,
    ``dtype``), ``Discrete``, ``MultiDiscrete``, ``MultiBinary``, ``Dict`` (key order kept) and
    ``Tuple``. The space's random generator state is not saved.

    :raises ValueError: for any other kind of space.
    """
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": str(space.dtype),
            "low": _array_to_data(space.low),
            "high": _array_to_data(space.high),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start), "dtype": str(space.dtype)}
    if isinstance(space, spaces.MultiDiscrete):
        return {
            "type": "MultiDiscrete",
            "nvec": space.nvec.tolist(),
            "start": space.start.tolist(),
            "dtype": str(space.dtype),
        }
    if isinstance(space, spaces.MultiBinary):
        n = space.n
        return {"type": "MultiBinary", "n": int(n) if np.isscalar(n) else [int(v) for v in n]}
    if isinstance(space, spaces.Dict):
        # A list of pairs, not a JSON object, so the key order is explicit for any reader.
        return {"type": "Dict", "spaces": [[key, space_to_data(sub)] for key, sub in space.spaces.items()]}
    if isinstance(space, spaces.Tuple):
        return {"type": "Tuple", "spaces": [space_to_data(sub) for sub in space.spaces]}
    raise ValueError(
        f"cannot save a space of type {type(space).__name__}; supported: Box, Discrete, MultiDiscrete, "
        "MultiBinary, Dict, Tuple"
    )


def space_from_data(d: Any, where: str = "space") -> gym.Space:
    """Rebuild a gymnasium space from :func:`space_to_data` output.

    :param d: the plain-data description.
    :param where: how to name ``d`` in error messages.
    :raises ValueError: if ``d`` is malformed or names an unknown kind of space.
    """
    if not isinstance(d, dict) or "type" not in d:
        raise ValueError(f"{where}: expected a dict with a 'type' key, got {type(d).__name__}")
    kind = d["type"]
    try:
        if kind == "Box":
            dtype = _dtype_from_data(d["dtype"], f"{where}.dtype")
            shape = _shape_from_data(d["shape"], f"{where}.shape")
            low = _array_from_data(d["low"], dtype, shape, f"{where}.low")
            high = _array_from_data(d["high"], dtype, shape, f"{where}.high")
            return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
        if kind == "Discrete":
            dtype = _dtype_from_data(d.get("dtype", "int64"), f"{where}.dtype")
            return spaces.Discrete(int(d["n"]), start=int(d.get("start", 0)), dtype=dtype)
        if kind == "MultiDiscrete":
            return spaces.MultiDiscrete(
                np.asarray(d["nvec"], dtype=np.int64),
                dtype=_dtype_from_data(d.get("dtype", "int64"), where),
                start=None if d.get("start") is None else np.asarray(d["start"], dtype=np.int64),
            )
        if kind == "MultiBinary":
            n = d["n"]
            return spaces.MultiBinary(int(n) if isinstance(n, int) else [int(v) for v in n])
        if kind == "Dict":
            pairs = d["spaces"]
            if not isinstance(pairs, list) or not all(isinstance(p, list) and len(p) == 2 for p in pairs):
                raise ValueError(f"{where}.spaces: expected a list of [key, space] pairs")
            return spaces.Dict({str(k): space_from_data(sub, f"{where}[{k!r}]") for k, sub in pairs})
        if kind == "Tuple":
            subs = d["spaces"]
            if not isinstance(subs, list):
                raise ValueError(f"{where}.spaces: expected a list of spaces")
            return spaces.Tuple([space_from_data(sub, f"{where}[{i}]") for i, sub in enumerate(subs)])
    except KeyError as e:
        raise ValueError(f"{where}: {kind} space description lacks the key {e.args[0]!r}") from e
    except (TypeError, AssertionError) as e:
        # gymnasium validates its arguments with assert / TypeError; turn them into a clear error.
        raise ValueError(f"{where}: invalid {kind} space description: {e}") from e
    raise ValueError(
        f"{where}: unknown space type {kind!r}; "
        "supported: Box, Discrete, MultiDiscrete, MultiBinary, Dict, Tuple"
    )


# ----------------------------------------------------------------------------------------------------
# Schedules
# ----------------------------------------------------------------------------------------------------


def schedule_to_data(x: float | Callable[[float], float]) -> dict[str, Any]:
    """Plain-data form of a learning-rate / clip-range value or schedule.

    - a Python or numpy number -> ``{"type": "float", "value": v}`` (restored as a float);
    - SB3's ``ConstantSchedule`` / ``LinearSchedule`` / ``FloatSchedule`` (the classes of
      ``stable_baselines3.common.utils`` in SB3 2.x) -> their parameters (restored as the same class);
    - any other callable ``f`` -> ``{"type": "constant", "value": f(1.0)}``: it is **saved as its value
      at progress_remaining = 1.0** (the start of training) and restored as a ``ConstantSchedule``,
      with a ``UserWarning``, because code is never pickled. Use SB3's schedule classes to keep a
      schedule's shape across save/load.

    :raises ValueError: if ``x`` is neither a number nor a callable returning a number.
    """
    if isinstance(x, (bool, np.bool_)):
        raise ValueError(f"a schedule must be a number or a callable, got the bool {x!r}")
    if isinstance(x, (int, float, np.integer, np.floating)):
        return {"type": "float", "value": _float_to_data(float(x))}
    if isinstance(x, FloatSchedule):
        return {"type": "FloatSchedule", "schedule": schedule_to_data(x.value_schedule)}
    if isinstance(x, ConstantSchedule):
        return {"type": "ConstantSchedule", "val": _float_to_data(float(x.val))}
    if isinstance(x, LinearSchedule):
        return {
            "type": "LinearSchedule",
            "start": _float_to_data(float(x.start)),
            "end": _float_to_data(float(x.end)),
            "end_fraction": float(x.end_fraction),
        }
    if callable(x):
        try:
            value = float(x(1.0))
        except (TypeError, ValueError) as e:
            raise ValueError(f"schedule {x!r} did not return a number at progress 1.0: {e}") from e
        warnings.warn(
            f"schedule {x!r} is not one of SB3's schedule classes; it is saved as its value at "
            f"progress_remaining=1.0 ({value}) and will load as ConstantSchedule({value}).",
            UserWarning,
            stacklevel=2,
        )
        return {"type": "constant", "value": _float_to_data(value), "from": repr(x)[:200]}
    raise ValueError(f"a schedule must be a number or a callable, got {type(x).__name__}")


def schedule_from_data(d: Any, where: str = "schedule") -> float | Callable[[float], float]:
    """Rebuild what :func:`schedule_to_data` saved (a float or an SB3 schedule object).

    :raises ValueError: if ``d`` is malformed.
    """
    if isinstance(d, (int, float)) and not isinstance(d, bool):
        return float(d)  # tolerate a bare number (e.g. hand-written configs)
    if not isinstance(d, dict) or "type" not in d:
        raise ValueError(f"{where}: expected a schedule dict with a 'type' key, got {d!r}")
    kind = d["type"]
    try:
        if kind == "float":
            return _float_from_data(d["value"], where)
        if kind == "constant":
            return ConstantSchedule(_float_from_data(d["value"], where))
        if kind == "ConstantSchedule":
            return ConstantSchedule(_float_from_data(d["val"], where))
        if kind == "LinearSchedule":
            return LinearSchedule(
                _float_from_data(d["start"], where),
                _float_from_data(d["end"], where),
                _float_from_data(d["end_fraction"], where),
            )
        if kind == "FloatSchedule":
            return FloatSchedule(schedule_from_data(d["schedule"], f"{where}.schedule"))
    except KeyError as e:
        raise ValueError(f"{where}: {kind} schedule lacks the key {e.args[0]!r}") from e
    raise ValueError(f"{where}: unknown schedule type {kind!r}")


# ----------------------------------------------------------------------------------------------------
# Zip files
# ----------------------------------------------------------------------------------------------------


def _save_path(path: PathLike) -> pathlib.Path:
    """SB3's rule: add ``.zip`` only when the path has no suffix at all."""
    path = pathlib.Path(path)
    if path.suffix == "":
        path = path.with_name(path.name + ".zip")
    return path


def _load_path(path: PathLike) -> pathlib.Path:
    """SB3's rule: try the path as given, then with ``.zip`` appended."""
    path = pathlib.Path(path)
    if not path.exists():
        with_zip = pathlib.Path(f"{path}.zip")
        if with_zip.exists():
            return with_zip
        raise FileNotFoundError(f"no model file at {path} (nor {with_zip})")
    return path


def atomic_write(path: pathlib.Path, write: Callable[[io.BufferedWriter], None]) -> None:
    """Write a file through ``write(fileobj)`` so that ``path`` is either the old file or the new one.

    The bytes go to a temporary file in the same directory (``os.replace`` is atomic only within one
    file system), which is flushed to disk and then renamed over ``path``. If ``write`` raises, the
    temporary file is removed and ``path`` is untouched.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        # BaseException: also clean up on KeyboardInterrupt; the exception is re-raised.
        try:
            os.unlink(tmp_name)
        except FileNotFoundError:
            pass
        raise


def save_zip(
    path: PathLike,
    data: dict[str, Any],
    state_dicts: dict[str, dict[str, Any]],
    pytorch_variables: dict[str, Any] | None = None,
) -> pathlib.Path:
    """Save a model in SB3's zip layout, with plain-JSON ``data`` only.

    :param path: target file (str or path-like); ``.zip`` is appended when it has no suffix, missing
        parent folders are created. The write is atomic: a crash mid-save leaves a previous file at
        ``path`` intact.
    :param data: class parameters; must be plain data (see :func:`to_plain_data`): convert spaces with
        :func:`space_to_data`, schedules with :func:`schedule_to_data`, classes to alias strings.
    :param state_dicts: ``{name: state_dict}``, each written as member ``<name>.pth``
        (e.g. ``"policy"``, ``"policy.optimizer"``).
    :param pytorch_variables: optional dict of extra tensors, written as ``pytorch_variables.pth``.
    :return: the path written.
    :raises ValueError: if ``data`` holds something that is not plain data (naming the key), or a state
        dict name is empty, contains ``/`` or collides with ``pytorch_variables``.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"data must be a dict, got {type(data).__name__}")
    json_data = json.dumps(to_plain_data(data, "data"), indent=4)
    for name in state_dicts:
        if not isinstance(name, str) or not name or "/" in name or "\\" in name:
            raise ValueError(f"state dict name {name!r} must be a non-empty string without path separators")
        if name == "pytorch_variables":
            raise ValueError("state dict name 'pytorch_variables' is reserved for the pytorch_variables arg")
    path = _save_path(path)

    def write(f: io.BufferedWriter) -> None:
        with zipfile.ZipFile(f, mode="w") as archive:
            archive.writestr("data", json_data)
            if pytorch_variables is not None:
                with archive.open("pytorch_variables.pth", mode="w", force_zip64=True) as member:
                    th.save(pytorch_variables, member)
            for name, state_dict in state_dicts.items():
                with archive.open(f"{name}.pth", mode="w", force_zip64=True) as member:
                    th.save(state_dict, member)
            archive.writestr("_stable_baselines3_version", sb3.__version__)
            archive.writestr("system_info.txt", get_system_info(print_info=False)[1])

    atomic_write(path, write)
    return path


def _find_serialized(obj: Any, where: str) -> list[str]:
    """Paths of every dict holding SB3's ``":serialized:"`` key, at any depth."""
    found = []
    if isinstance(obj, dict):
        if SERIALIZED_KEY in obj:
            found.append(where)
        for key, value in obj.items():
            found.extend(_find_serialized(value, f"{where}[{key!r}]"))
    elif isinstance(obj, list):
        for i, value in enumerate(obj):
            found.extend(_find_serialized(value, f"{where}[{i}]"))
    return found


def _read_member(archive: zipfile.ZipFile, name: str, path: pathlib.Path) -> bytes:
    try:
        return archive.read(name)
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as e:
        # BadZipFile covers CRC mismatches; zlib/EOF errors come from truncated compressed data.
        raise ValueError(f"{path}: member {name!r} is corrupt or truncated ({e})") from e


def _load_data(raw: bytes, path: pathlib.Path, allow_pickle: bool, custom_objects: dict[str, Any]) -> dict:
    try:
        json_string = raw.decode("utf-8")
        parsed = json.loads(json_string)
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: member 'data' is not UTF-8 text ({e})") from e
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: member 'data' is not valid JSON ({e})") from e
    if not isinstance(parsed, dict):
        raise ValueError(f"{path}: member 'data' must hold a JSON object, got {type(parsed).__name__}")

    # custom_objects replace entries without looking at them, as in SB3's json_to_data: this is the
    # safe way to load an SB3 file whose pickled entries you can supply yourself.
    data = {key: custom_objects.get(key, value) for key, value in parsed.items()}
    plain = {key: value for key, value in data.items() if key not in custom_objects}
    pickled = _find_serialized(plain, "data")
    if not pickled:
        return data
    if not allow_pickle:
        raise ValueError(
            f"{path}: refusing to unpickle the data entries {', '.join(pickled)} (SB3 stores objects it "
            f"cannot write as JSON as pickled ':serialized:' blobs). {_PICKLE_RISK}, or pass "
            "custom_objects={key: value} to replace those entries without unpickling them."
        )
    # Opted in: SB3's loader (cloudpickle) handles its own top-level ':serialized:' entries.
    from stable_baselines3.common.save_util import json_to_data

    return json_to_data(json_string, custom_objects=custom_objects or None)


def _load_pth(raw: bytes, name: str, path: pathlib.Path, allow_pickle: bool, device: th.device | str) -> Any:
    try:
        return th.load(io.BytesIO(raw), map_location=device, weights_only=True)
    except UnpicklingError as e:
        # The restricted unpickler met something other than tensors / plain containers.
        if not allow_pickle:
            first_line = str(e).strip().splitlines()[-1][:300] if str(e).strip() else type(e).__name__
            raise ValueError(
                f"{path}: member {name!r} holds objects that torch.load(weights_only=True) refuses to "
                f"build ({first_line}). {_PICKLE_RISK}."
            ) from e
    except Exception as e:
        # torch raises RuntimeError (and others) for truncated or garbled checkpoints.
        raise ValueError(f"{path}: member {name!r} is not a readable torch file ({e})") from e
    # Opted in: the full unpickler, as SB3 < 2.x used to. Only reached with allow_pickle=True.
    try:
        return th.load(io.BytesIO(raw), map_location=device, weights_only=False)
    except Exception as e:
        raise ValueError(
            f"{path}: member {name!r} could not be loaded even with allow_pickle=True ({e})"
        ) from e


def load_zip(
    path: PathLike,
    allow_pickle: bool = False,
    device: th.device | str = "cpu",
    custom_objects: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], dict[str, dict[str, Any]], dict[str, Any] | None]:
    """Load a model file written by :func:`save_zip` (or by SB3) without executing code from it.

    :param path: the file; if it does not exist, ``path + ".zip"`` is tried (as SB3 does).
    :param allow_pickle: opt-in for files **you trust**: unpickle SB3's ``':serialized:'`` data entries
        (with SB3's ``json_to_data``) and load ``.pth`` members that ``weights_only`` loading refuses
        with ``torch.load(weights_only=False)``. Default ``False``: nothing is unpickled.
    :param device: ``map_location`` for the tensors.
    :param custom_objects: ``{key: value}`` replacing top-level ``data`` entries without reading them
        (as SB3's ``custom_objects``), e.g. to load an SB3 file's pickled entries safely.
    :return: ``(data, state_dicts, pytorch_variables)``: the ``data`` dict, ``{name: state_dict}`` from
        every ``<name>.pth`` member, and the ``pytorch_variables`` dict (``None`` if absent).
    :raises FileNotFoundError: if neither ``path`` nor ``path.zip`` exists.
    :raises ValueError: for a truncated or non-zip file, a missing or malformed ``data`` member, a
        corrupt ``.pth`` member, or content that would need unpickling when ``allow_pickle`` is False.
    """
    path = _load_path(path)
    custom_objects = dict(custom_objects or {})
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, EOFError, OSError) as e:
        raise ValueError(f"{path}: not a valid zip archive (truncated, or not a model file): {e}") from e
    with archive:
        names = archive.namelist()
        # .pth members are stored uncompressed and are zip files themselves, so a model file cut short
        # can look like the inner checkpoint's archive, starting part-way into the file. A real model
        # file's first member starts at offset 0.
        first_offset = min((info.header_offset for info in archive.infolist()), default=0)
        if first_offset != 0:
            raise ValueError(
                f"{path}: not a valid zip archive (truncated, or not a model file): the only zip directory "
                f"found describes an archive starting at byte {first_offset}"
            )
        if "data" not in names:
            raise ValueError(
                f"{path}: zip archive has no 'data' member, so it is not an SB3 / sb3_marl_gnn model file "
                f"(members: {names[:10]})"
            )
        data = _load_data(_read_member(archive, "data", path), path, allow_pickle, custom_objects)

        state_dicts: dict[str, dict[str, Any]] = {}
        pytorch_variables = None
        for name in names:
            if not name.endswith(".pth"):
                continue
            obj = _load_pth(_read_member(archive, name, path), name, path, allow_pickle, device)
            # "tensors.pth" is the pre-0.9 SB3 name of "pytorch_variables.pth".
            if name in ("pytorch_variables.pth", "tensors.pth"):
                pytorch_variables = obj
            else:
                state_dicts[name[: -len(".pth")]] = obj
    return data, state_dicts, pytorch_variables
