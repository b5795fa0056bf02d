"""The one pytree idiom of the package: frozen dataclasses registered with JAX."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax

__all__ = ["pytree_dataclass"]


def pytree_dataclass(cls=None, *, meta: tuple[str, ...] = ()):
    """Make ``cls`` a frozen dataclass registered as a JAX pytree.

    Fields named in ``meta`` are static aux data (hashable, part of the compiled
    signature); every other field is a pytree child (traced under ``jit``/``vmap``).
    This is the one pytree idiom of the package: ``Params``, the frame, the state and
    every table use it, and so should user extensions.
    """

    def wrap(c):
        c = dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        data = [n for n in names if n not in meta]
        return jax.tree_util.register_dataclass(c, data_fields=data, meta_fields=list(meta))

    return wrap if cls is None else wrap(cls)
