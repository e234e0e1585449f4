"""Named size presets of a policy config (``--policy.preset=cpu``), written once for every policy type.

A preset fills fields that are still at their class defaults; a value given on the command line (or
saved in a checkpoint's config) is kept. Nested fields are dotted (``"action_head.down_dims"``).
Applying a preset twice changes nothing, so a saved config reloads as it was saved.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any


def _default(owner: type, name: str) -> Any:
    for f in dataclasses.fields(owner):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
    raise AttributeError(f"{owner.__name__} has no dataclass field {name!r}")


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return tuple(a) == tuple(b)
    return a == b


def apply_preset(config: Any, presets: Mapping[str, Mapping[str, Any]], name: str | None) -> None:
    """Fill ``config``'s fields named by preset ``name`` where they are still at their class defaults.

    Args:
        config: a dataclass config instance (its nested dataclass fields are reached by dotted names).
        presets: preset name -> {dotted field name: value}.
        name: the preset to apply, or None (nothing to do).
    Raises:
        ValueError: an unknown preset name.
    """
    if name is None:
        return
    if name not in presets:
        raise ValueError(f"preset must be one of {sorted(presets)} or None, got {name!r}")
    for path, value in presets[name].items():
        *parents, field_name = path.split(".")
        owner = config
        for parent in parents:
            owner = getattr(owner, parent)
        if _same(getattr(owner, field_name), _default(type(owner), field_name)):
            setattr(owner, field_name, value)
