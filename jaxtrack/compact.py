"""Compaction: the points that pass the cheap cuts, gathered into the smallest static bucket.

Why
---
A frame of the paper's rig has 153,216 depth pixels; after the range and workspace cuts
about 8,500 are left (the floor and the room are outside the box), and a few hundred to a
few thousand reach clustering. Every pass over all ``N`` pixels costs a fixed ~0.1 ms on
XLA:CPU even for trivial arithmetic, so the work after the cuts -- the self-filter, the
background model, voxelisation and the cluster table -- is done on the candidates only.
Shapes stay static (one compilation, no host round trip): the candidates are gathered into
the smallest of a few fixed *buckets* that holds them all, and ``lax.switch`` runs the
body compiled for that bucket. The last bucket is ``N`` itself, so nothing is ever lost.

How
---
The flat ``(N,)`` inputs are cut into blocks of ``block`` consecutive entries (16: one cache
line of float32). A block is *active* when it holds any candidate; an exclusive prefix
count over the ``N / block`` block flags (:func:`exclusive_count`, blocked triangular
matmuls) gives each active block its rows in the bucket, and each input is gathered at
those rows. Candidates stay in input order, so camera ``c``'s pixels still come before
camera ``c + 1``'s. Per-point results are scattered back to ``N`` rows only where a caller
asks for them (``Config.point_labels``).

Blocks suit depth images, where a surface fills runs of neighbouring pixels. A point
cloud in no scan order (merged, shuffled or voxel-downsampled clouds) spreads its
candidates over nearly every block, and by blocks it would take the whole-input bucket
however few the candidates are. With ``by_points`` (the step's choice when its input is a
point cloud alone, ``Config.num_cameras == 0``) the candidates are gathered one by one
instead: an exclusive prefix count and a scatter over all ``N`` entries, in input order,
and the bucket sized by their number. The choice is static: on XLA:CPU a per-frame
choice (a ``lax.cond`` on the index vector) made the paper rig's cuts stage slower than
either way alone, and on a depth image the one-by-one way's ``N``-wide scatter costs more
than the gather by blocks.

Under ``vmap`` a ``lax.switch`` with a batched index runs every branch (still correct,
slower): a sweep over perception parameters pays for all buckets.

Public: :func:`bucketed`, :func:`gather` / :func:`bucket_points` / :func:`blocks_needed` /
:func:`active_blocks` (one bucket's input, for timing a stage alone), :func:`exclusive_count`, :func:`bucket_index`,
:func:`bucket_sizes`, :func:`block_size`, ``POINT_BUCKETS``.
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Bool

__all__ = ["POINT_BUCKETS", "bucketed", "gather", "bucket_points", "active_blocks", "blocks_needed", "exclusive_count", "bucket_index", "bucket_sizes", "block_size"]

#: Point buckets (points after the cuts, in whole blocks) tried in order; the input size N
#: is always appended as the last one.
POINT_BUCKETS: tuple[int, ...] = (8192, 16384, 32768, 65536)


def exclusive_count(mask: Bool[Array, "L"], block: int = 32):
    """Exclusive prefix count of ``mask`` and its total, by blocked triangular matmuls
    (XLA:CPU's cumsum is several times slower).

    Exact for L < 2**24 (float32 integers). Returns ``(pos (L,) int32, total () int32)``.
    """
    def inclusive(v):  # float32 (L,) -> inclusive prefix sum
        n = v.shape[0]
        c = -(-n // block)
        w = jnp.pad(v, (0, c * block - n)).reshape(c, block)
        tri = jnp.triu(jnp.ones((block, block), jnp.float32))
        w = jnp.dot(w, tri, precision=lax.Precision.HIGHEST)
        if c > 1:
            tot = w[:, -1]
            w = w + (inclusive(tot) - tot)[:, None]
        return w.reshape(-1)[:n]

    v = mask.astype(jnp.float32)
    inc = inclusive(v)
    return (inc - v).astype(jnp.int32), inc[-1].astype(jnp.int32)


def bucket_index(count, sizes: Sequence[int]):
    """Index of the first static size that holds ``count`` (the last one always does)."""
    idx = jnp.int32(0)
    for s in sizes[:-1]:
        idx = idx + (count > s).astype(jnp.int32)
    return idx


def bucket_sizes(candidates: Sequence[int], last: int, minimum: int = 1) -> tuple[int, ...]:
    """The sorted distinct sizes of ``candidates`` clipped to ``[minimum, last]``, plus ``last``."""
    return tuple(sorted({int(min(max(c, minimum), last)) for c in candidates} | {int(last)}))


def block_size(n: int) -> int:
    """The block (16, else 8, else 32 with padding) that ``n`` entries are cut into."""
    for b in (16, 8, 32):
        if n % b == 0:
            return b
    return 32


def _rows(x, total: int, block: int):
    """(N, ...) -> (total, block, ...), zero-padded at the end when N is not whole blocks."""
    n = x.shape[0]
    if total * block != n:
        x = jnp.pad(x, [(0, total * block - n)] + [(0, 0)] * (x.ndim - 1))
    return x.reshape((total, block) + x.shape[1:])


def _layout(n: int) -> tuple[int, int]:
    """``(block, total)``: the block size of ``n`` entries and the number of blocks."""
    block = block_size(n)
    return block, -(-n // block)


def _block_sizes(points: Sequence[int], block: int, total: int) -> tuple[int, ...]:
    """The buckets in whole blocks (``total``, the whole input, appended)."""
    return bucket_sizes([-(-b // block) for b in points], total)


def _source_blocks(act, rank, nblocks: int, total: int, block: int):
    """The input rows (``nblocks * block``,) of the first ``nblocks`` active blocks, in input
    order; ``>= N`` marks a padding row."""
    src = jnp.full((nblocks,), total, jnp.int32).at[jnp.where(act, rank, nblocks)].set(
        jnp.arange(total, dtype=jnp.int32), mode="drop", unique_indices=True)
    return (src[:, None] * block + jnp.arange(block, dtype=jnp.int32)).reshape(nblocks * block)


def _source_points(mask, pos, rows: int):
    """The input rows (``rows``,) of the first ``rows`` entries where ``mask`` holds, in input
    order (``pos``: their exclusive prefix count); ``N`` marks a padding row."""
    n = mask.shape[0]
    return jnp.full((rows,), n, jnp.int32).at[jnp.where(mask, pos, rows)].set(
        jnp.arange(n, dtype=jnp.int32), mode="drop", unique_indices=True)


def _prepare(mask, total: int, block: int, by_points: bool):
    """``(act, rank, need)``: what a bucket's rows are picked from (the active blocks and their
    exclusive count, or with ``by_points`` the entries and theirs) and the blocks they need."""
    if by_points:
        rank, npts = exclusive_count(mask)
        return mask, rank, (npts + block - 1) // block
    act = _rows(mask, total, block).any(axis=1)
    rank, nact = exclusive_count(act)
    return act, rank, nact


def _source(act, rank, nblocks: int, total: int, block: int, by_points: bool):
    """The input rows of the bucket of ``nblocks`` blocks (:func:`_prepare`'s ``act, rank``)."""
    if by_points:
        return _source_points(act, rank, nblocks * block)
    return _source_blocks(act, rank, nblocks, total, block)


def _take(xs: tuple, src) -> tuple:
    """Rows ``src`` of every input (zeros for a padding row)."""
    return tuple(x.at[src].get(mode="fill", fill_value=0) for x in xs)


def _put(p, fill, src, n: int):
    """A bucket's per-point result (P, ...) back to the N input rows ``src`` (``fill`` elsewhere)."""
    return jnp.full((n,) + p.shape[1:], fill, p.dtype).at[src].set(p, mode="drop", unique_indices=True)


def gather(mask: Bool[Array, "N"], inputs: tuple, points: int, by_points: bool = False) -> tuple:
    """What the body of the bucket of ``points`` points sees (for timing a stage alone):
    the inputs' rows in the blocks where ``mask`` holds any True, in order, padded with
    zeros -- with ``by_points``, the entries where ``mask`` holds, in order (as
    :func:`bucketed`); those beyond the bucket are left out."""
    block, total = _layout(mask.shape[0])
    act, rank, _ = _prepare(mask, total, block, by_points)
    return _take(tuple(inputs), _source(act, rank, int(min(-(-points // block), total)), total, block, by_points))


def bucket_points(count_blocks: int, n: int, points: Sequence[int] = POINT_BUCKETS) -> int:
    """The bucket (in points) :func:`bucketed` uses when the candidates need ``count_blocks``
    blocks (:func:`blocks_needed`)."""
    block, total = _layout(n)
    return int(next(s for s in _block_sizes(points, block, total) if s >= count_blocks)) * block


def active_blocks(mask) -> int:
    """Host helper: how many blocks of ``mask`` (N,) hold any True."""
    m = np.asarray(mask, bool)
    block, total = _layout(m.shape[0])
    return int(np.pad(m, (0, total * block - m.shape[0])).reshape(total, block).any(axis=1).sum())


def blocks_needed(mask, by_points: bool = False) -> int:
    """Host helper: the blocks :func:`bucketed` sizes the bucket of ``mask`` (N,) by: its
    active blocks, or with ``by_points`` its True entries in whole blocks."""
    m = np.asarray(mask, bool)
    if by_points:
        return -(-int(m.sum()) // _layout(m.shape[0])[0])
    return active_blocks(m)


def bucketed(mask: Bool[Array, "N"], inputs: tuple, body: Callable, *, points: Sequence[int] = POINT_BUCKETS,
             fills: tuple = (), by_points: bool = False):
    """Run ``body`` on the entries of ``inputs`` in the blocks where ``mask`` holds any True
    (with ``by_points``: on the entries where it holds, gathered one by one).

    Args:
      mask: (N,) bool, the entries the body must see (by blocks the rest of a block rides
        along).
      inputs: tuple of arrays with leading axis N (``mask`` itself should be one of them
        when the body needs it).
      body: ``body(compacted inputs (P, ...), full) -> (result, per_point)``; ``full`` (static
        bool) is True in the last bucket, where the inputs are not reordered (P = N rounded up
        to whole blocks). ``result`` is any pytree of fixed shapes; ``per_point`` a tuple of
        (P, ...) arrays, returned scattered back to N rows.
      points: static bucket sizes in points (N is appended).
      fills: one fill value per ``per_point`` array for the rows the body did not see.
      by_points: static; gather the True entries one by one (for input in no scan order:
        the bucket is sized by their number, at the cost of a prefix count and a scatter
        over all N entries) instead of by blocks.
    Returns:
      ``(result, per_point (N, ...) tuple)``.
    """
    n = mask.shape[0]
    block, total = _layout(n)
    with jax.named_scope("compact"):
        act, rank, need = _prepare(mask, total, block, by_points)
    sizes = _block_sizes(points, block, total)

    def branch(nblocks: int):
        def run(act, rank, *xs):
            if nblocks == total:
                res, per = body(tuple(_rows(x, total, block).reshape((-1,) + x.shape[1:]) for x in xs), True)
                return res, tuple(p[:n] for p in per)
            with jax.named_scope("compact"):
                src = _source(act, rank, nblocks, total, block, by_points)
                cx = _take(xs, src)
            res, per = body(cx, False)
            if len(per) != len(fills):
                raise ValueError(f"bucketed: {len(per)} per-point outputs but {len(fills)} fill values")
            with jax.named_scope("scatter_back"):
                out = tuple(_put(p, fill, src, n) for p, fill in zip(per, fills))
            return res, out

        return run

    return lax.switch(bucket_index(need, sizes), [branch(s) for s in sizes], act, rank, *inputs)
