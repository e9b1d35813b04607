"""Nested frozen configs whose sub-configs' fields are also reachable by their own names.

A config class lists its sub-configs in ``GROUPS`` (field name -> dataclass), e.g. ``QPGConfig.GROUPS = {"net":
NetworkConfig, ...}``. Field names are unique across a class and its groups, so ``replace(cfg, seed=1)`` can set
``cfg.run.seed``, and a dict written flat (before the groups existed) can be nested when it is read."""

from __future__ import annotations

import dataclasses


def groups(cls) -> dict:
    """The sub-configs of ``cls`` by field name ({} for a class without any)."""
    return getattr(cls, "GROUPS", {})


def group_of(cls, name: str) -> str | None:
    """The group of ``cls`` holding the field ``name``, or None for the class's own fields (and unknown names)."""
    for group, sub in groups(cls).items():
        if name in sub.__dataclass_fields__:
            return group
    return None


def replace(obj, **changes):
    """``dataclasses.replace`` that also takes the fields of ``obj``'s sub-configs by their own names."""
    top, nested = {}, {}
    for name, value in changes.items():
        group = group_of(type(obj), name)
        if group is None:
            top[name] = value
        else:
            nested.setdefault(group, {})[name] = value
    for group, fields in nested.items():
        top[group] = dataclasses.replace(top.get(group, getattr(obj, group)), **fields)
    return dataclasses.replace(obj, **top)


def nest(cls, d: dict) -> dict:
    """A dict of ``cls``'s fields with its sub-configs' fields written flat moved into their groups (a nested dict
    comes back unchanged)."""
    d = dict(d)
    for name in [k for k in d if group_of(cls, k) is not None]:
        d.setdefault(group_of(cls, name), {})[name] = d.pop(name)
    return d
