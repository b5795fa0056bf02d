"""Time-of-flight sensor effects on a clean depth image, all seeded with jax.random keys.

Applied in this order to each camera's clean depth ``z`` (0 = no return):

1. flying pixels (optional): at a depth discontinuity (a 4-neighbour whose depth differs by
   more than ``flying_edge`` metres, both with a return), with probability ``flying_prob``
   the pixel reports a mix ``z + a * (z_neighbour - z)``, ``a ~ U(0, 1)`` — the
   foreground/background blend a ToF pixel straddling an edge measures;
2. depth noise growing with distance: ``z + sqrt((sigma_rel z)^2 + sigma_abs^2) * n``,
   ``n ~ N(0, 1)`` (default sigma = 1 % of the depth);
3. dropouts: each return is lost (0) with probability ``dropout`` (a dropped pixel never
   also flies: the two events share one uniform draw);
4. range: returns outside ``[range_min, range_max]`` (pico flexx: 0.1-4 m) are invalid (0).

The parameters are a traced pytree, so changing them never recompiles.
"""

from __future__ import annotations

from dataclasses import field, fields

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..types import pytree_dataclass

__all__ = ["NoiseParams", "apply_noise", "noise_from_dict"]


def _f(x):
    return jnp.asarray(x, jnp.float32)


def _d(x):
    return field(default_factory=lambda: _f(x))


@pytree_dataclass
class NoiseParams:
    """Sensor model parameters (all traced scalars; see the module docstring)."""

    sigma_rel: Array = _d(0.01)
    sigma_abs: Array = _d(0.0)
    dropout: Array = _d(0.005)
    flying_prob: Array = _d(0.0)
    flying_edge: Array = _d(0.05)
    range_min: Array = _d(0.1)
    range_max: Array = _d(4.0)


def noise_from_dict(d: dict | None, where: str = "noise") -> NoiseParams:
    """NoiseParams from a mapping; unknown keys and bad values raise naming ``where.key``."""
    d = {} if d is None else d
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a mapping, got {d!r}")
    known = [f.name for f in fields(NoiseParams)]
    bad = sorted(set(d) - set(known))
    if bad:
        raise ValueError(f"{where}: unknown key(s) {bad}; known keys: {known}")
    kw = {}
    for k, v in d.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
            raise ValueError(f"{where}.{k}: expected a number >= 0, got {v!r}")
        if k in ("dropout", "flying_prob") and v > 1:
            raise ValueError(f"{where}.{k}: a probability must be <= 1, got {v!r}")
        kw[k] = _f(v)
    out = NoiseParams(**kw)
    if float(out.range_min) >= float(out.range_max):
        raise ValueError(f"{where}.range_min must be below {where}.range_max")
    return out


def _edges(z: Float[Array, "H W"]):
    """For each pixel: depth of the 4-neighbour with the largest jump (both with a return)
    and that jump (0 where there is none)."""
    pad = jnp.pad(z, 1, mode="edge")
    nbrs = jnp.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])  # (4,H,W)
    jump = jnp.where((nbrs > 0) & (z > 0)[None], jnp.abs(nbrs - z[None]), 0.0)
    k = jnp.argmax(jump, axis=0)
    return jnp.take_along_axis(nbrs, k[None], axis=0)[0], jnp.max(jump, axis=0)


def apply_noise(key, depth: Float[Array, "C H W"], p: NoiseParams) -> tuple[Float[Array, "C H W"], Bool[Array, "C H W"]]:
    """Noisy depth (C,H,W) float32 (0 = invalid) and ``clean`` (C,H,W) bool: the pixel has a
    valid return that is not a flying pixel (its clean depth is the true surface).

    Two random numbers per pixel: a normal ``n`` (the depth noise, with variance
    ``(sigma_rel z)^2 + sigma_abs^2``) and a uniform ``u``: ``u < dropout`` drops the
    return; ``dropout <= u < dropout + flying_prob`` makes an edge pixel fly with blend
    ``a = (u - dropout) / flying_prob`` (uniform on [0, 1) given that it flies).
    """

    def one(k, z):
        kn, ku = jax.random.split(k)
        n = jax.random.normal(kn, z.shape)
        u = jax.random.uniform(ku, z.shape)
        zn_edge, jump = _edges(z)
        fly_u = u - p.dropout
        flew = (jump > p.flying_edge) & (fly_u >= 0.0) & (fly_u < p.flying_prob)
        a = fly_u / jnp.maximum(p.flying_prob, 1e-30)
        zf = jnp.where(flew, z + a * (zn_edge - z), z)
        sigma = jnp.sqrt((p.sigma_rel * zf) ** 2 + p.sigma_abs**2)
        zn = zf + sigma * n
        keep = (z > 0) & (u >= p.dropout) & (zn >= p.range_min) & (zn <= p.range_max)
        return jnp.where(keep, zn, 0.0).astype(jnp.float32), keep & ~flew

    with jax.named_scope("sensor_noise"):
        keys = jax.random.split(key, depth.shape[0])
        return jax.vmap(one)(keys, depth)
