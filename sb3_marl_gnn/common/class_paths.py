"""Class-valued constructor arguments saved by import path (``docs/design.md``, "Safe loading").

A model file holds plain JSON data only, so a class such as ``optimizer_class=th.optim.AdamW`` or
``replay_buffer_class=TeamReplayBuffer`` is written as ``{"__class_path__": "torch.optim.adamw.AdamW"}``
and resolved on load by importing the module only when it lies in an allow-listed package. A file can
therefore name a class but never make ``load`` import or run code outside those packages.
"""

from __future__ import annotations

import importlib
from typing import Any

CLASS_KEY = "__class_path__"

# Packages whose classes a model file may name. Importing their modules runs only their own code.
ALLOWED_PREFIXES: tuple[str, ...] = ("torch.", "stable_baselines3.", "sb3_marl_gnn.", "torch_geometric.")


def class_to_data(cls: type) -> dict[str, str]:
    """The plain-data form of a class.

    Args:
        cls: a class defined at module level in an allow-listed package.

    Returns:
        ``{"__class_path__": "module.QualName"}``.

    Raises:
        TypeError: if ``cls`` is not a class.
        ValueError: if it is not importable by name from an allow-listed package.
    """
    if not isinstance(cls, type):
        raise TypeError(f"expected a class, got {cls!r}")
    path = f"{cls.__module__}.{cls.__qualname__}"
    if "<locals>" in cls.__qualname__ or not path.startswith(ALLOWED_PREFIXES):
        raise ValueError(f"the class {path} cannot be saved by name: only module-level classes of "
                         f"{', '.join(p.rstrip('.') for p in ALLOWED_PREFIXES)} can; pass it again to load()")
    return {CLASS_KEY: path}


def is_class_data(value: Any) -> bool:
    """Whether ``value`` is the plain-data form written by :func:`class_to_data`."""
    return isinstance(value, dict) and set(value) == {CLASS_KEY} and isinstance(value[CLASS_KEY], str)


def class_from_data(value: dict[str, str], where: str = "class") -> type:
    """Resolve the class named by :func:`class_to_data`'s output.

    Args:
        value: ``{"__class_path__": "module.QualName"}``.
        where: what is being read, for error messages.

    Returns:
        The class.

    Raises:
        ValueError: if the path is outside the allow-list, does not exist, or is not a class.
    """
    path = value[CLASS_KEY]
    if not path.startswith(ALLOWED_PREFIXES):
        raise ValueError(f"{where}: the class {path!r} is outside the allowed packages "
                         f"{[p.rstrip('.') for p in ALLOWED_PREFIXES]}; pass the class to load() instead")
    module_name, _, qualname = path.rpartition(".")
    # The qualified name may be nested (Outer.Inner): import the longest module prefix that exists.
    parts = path.split(".")
    obj: Any = None
    for cut in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        try:
            for attr in parts[cut:]:
                obj = getattr(obj, attr)
        except AttributeError:
            obj = None
        break
    if not isinstance(obj, type):
        raise ValueError(f"{where}: {path!r} ({module_name}.{qualname}) is not a class of this installation")
    return obj


def encode_classes(value: Any) -> Any:
    """``value`` with every class inside (lists, tuples, dicts) replaced by its plain-data form."""
    if isinstance(value, type):
        return class_to_data(value)
    if isinstance(value, dict):
        return {k: encode_classes(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(encode_classes(v) for v in value)
    return value


def decode_classes(value: Any, where: str = "data") -> Any:
    """Inverse of :func:`encode_classes`: resolve every class path inside ``value``."""
    if is_class_data(value):
        return class_from_data(value, where)
    if isinstance(value, dict):
        return {k: decode_classes(v, f"{where}[{k!r}]") for k, v in value.items()}
    if isinstance(value, list):
        return [decode_classes(v, where) for v in value]
    return value
