"""CSR helpers: block matrices in component-major order, int32 indices, stacking, diagonal blocks.

The block operators of this package act on ``(k, n)`` tensors: ``n`` nodes (vertices, aggregates) with
``k`` unknowns each, stored component-major (node ``v``, component ``r`` is scalar index ``r·n + v``), so
that a ``(n, k)`` field enters a product as ``a.T.reshape(-1)``. In that order a block matrix's CSR arrays
are plain reshapes of its blocks once they are grouped by block row (:func:`block_csr`).

Written by hand rather than with ``torch.sparse`` constructors alone: a COO ``coalesce`` of the scalar
entries took ~50 ms for a 26k-edge mesh, and int32 indices give ~1.7x faster products on CPU.
"""
from __future__ import annotations

import warnings
from typing import Sequence

import torch
from torch import Tensor

__all__ = ["csr_tensor", "block_csr", "csr_int32", "vstack_csr", "csr_diagonal_blocks"]

_INT32_MAX = 2 ** 31 - 1


def csr_tensor(crow_indices: Tensor, col_indices: Tensor, values: Tensor, size: Sequence[int]) -> Tensor:
    """``torch.sparse_csr_tensor`` without invariant checks (the caller builds valid arrays) and without the
    beta-status warnings.

    Args:
        crow_indices: ``(R + 1,)`` int32 or int64 row pointers.
        col_indices: ``(nnz,)`` column of each entry (same integer dtype).
        values: ``(nnz,)`` entries.
        size: ``(R, C)``.

    Returns:
        A sparse CSR tensor ``(R, C)``; repeated ``(row, col)`` entries are summed by its products.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import csr_tensor
        >>> M = csr_tensor(torch.tensor([0, 1, 3]), torch.tensor([1, 0, 1]), torch.tensor([2.0, 3.0, 4.0]), (2, 2))
        >>> M.to_dense()
        tensor([[0., 2.],
                [3., 4.]])
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Sparse CSR tensor support is in beta.*")
        warnings.filterwarnings("ignore", message=".*Sparse invariant checks are implicitly disabled.*")
        return torch.sparse_csr_tensor(crow_indices, col_indices, values, tuple(size), check_invariants=False)


def block_csr(brow: Tensor, bcol: Tensor, bval: Tensor, nrows: int, ncols: int, rows_sorted: bool = False) -> Tensor:
    """Scalar CSR matrix of ``(p, q)`` blocks at block positions ``(brow, bcol)``, component-major.

    Block row ``v``, component ``r`` is scalar row ``r·nrows + v`` (columns alike), so that ``(n, q)``
    fields enter as ``a.T.reshape(-1)``. Columns within a row stay unsorted and repeated positions stay
    repeated entries; ``torch.mv`` sums both. Indices are int32 where they fit.

    Args:
        brow: ``(B,)`` block row of each block, in ``[0, nrows)``.
        bcol: ``(B,)`` block column of each block, in ``[0, ncols)``.
        bval: ``(B, p, q)`` the blocks.
        nrows: number of block rows.
        ncols: number of block columns.
        rows_sorted: ``brow`` is already non-decreasing (skips one stable sort).

    Returns:
        Sparse CSR tensor ``(p·nrows, q·ncols)``.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import block_csr
        >>> blocks = torch.arange(8.0).reshape(2, 2, 2)
        >>> M = block_csr(torch.tensor([0, 1]), torch.tensor([0, 1]), blocks, 2, 2)  # block diagonal
        >>> M.to_dense()  # component-major: rows (r=0, v=0), (0, 1), (1, 0), (1, 1)
        tensor([[0., 0., 1., 0.],
                [0., 4., 0., 5.],
                [2., 0., 3., 0.],
                [0., 6., 0., 7.]])
    """
    if bval.dim() != 3 or brow.shape != bval.shape[:1] or bcol.shape != bval.shape[:1]:
        raise ValueError(f"block_csr expects brow, bcol (B,) and bval (B, p, q), got {tuple(brow.shape)}, "
                         f"{tuple(bcol.shape)}, {tuple(bval.shape)}")
    dev = bval.device
    _, p, q = bval.shape
    if not rows_sorted:
        # int32 keys sort ~2.5x faster than int64 on CPU; stable, so equal rows keep their (deterministic) order.
        order = torch.sort(brow.to(torch.int32) if nrows < _INT32_MAX else brow, stable=True).indices
        bval, bcol = bval[order], bcol[order]
    nnz = bval.numel()
    itype = torch.int32 if max(nnz, nrows * p, ncols * q) < _INT32_MAX else torch.int64
    cols = bcol.to(itype)[:, None] + torch.arange(q, device=dev, dtype=itype) * ncols  # (B, q)
    counts = (torch.bincount(brow, minlength=nrows) * q).to(itype).repeat(p)  # entries per scalar row
    crow = torch.zeros(p * nrows + 1, dtype=itype, device=dev)
    crow[1:] = torch.cumsum(counts, 0)
    return csr_tensor(crow, cols.expand(p, -1, -1).reshape(-1), bval.transpose(0, 1).reshape(-1),
                      (p * nrows, q * ncols))


def csr_int32(M: Tensor) -> Tensor:
    """The CSR matrix ``M`` (e.g. a sparse product's, with int64 indices) with int32 indices where they fit:
    ~1.7x faster products on CPU.

    Args:
        M: sparse CSR tensor ``(R, C)``.

    Returns:
        The same matrix ``(R, C)``, sharing ``M``'s values.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import csr_int32
        >>> csr_int32(torch.eye(3).to_sparse_csr()).crow_indices().dtype
        torch.int32
    """
    crow, col = M.crow_indices(), M.col_indices()
    if M._nnz() < _INT32_MAX and max(M.shape) < _INT32_MAX:
        crow, col = crow.to(torch.int32), col.to(torch.int32)
    return csr_tensor(crow, col, M.values(), M.shape)


def vstack_csr(A: Tensor, B: Tensor) -> Tensor:
    """``[A; B]`` of two CSR matrices with as many columns: one sparse product gives both ``A y`` and ``B y``.

    Args:
        A: sparse CSR ``(R1, C)``.
        B: sparse CSR ``(R2, C)``.

    Returns:
        Sparse CSR ``(R1 + R2, C)`` with int32 indices where they fit.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import vstack_csr
        >>> vstack_csr(torch.eye(2).to_sparse_csr(), torch.ones(1, 2).to_sparse_csr()).to_dense()
        tensor([[1., 0.],
                [0., 1.],
                [1., 1.]])
    """
    if A.shape[1] != B.shape[1]:
        raise ValueError(f"vstack_csr needs as many columns, got {tuple(A.shape)} and {tuple(B.shape)}")
    ca, cb = A.crow_indices(), B.crow_indices().to(A.crow_indices().dtype)
    crow = torch.cat([ca, cb[1:] + ca[-1]])
    col = torch.cat([A.col_indices(), B.col_indices().to(A.col_indices().dtype)])
    return csr_int32(csr_tensor(crow, col, torch.cat([A.values(), B.values()]), (A.shape[0] + B.shape[0], A.shape[1])))


def csr_diagonal_blocks(M: Tensor, n: int, m: int) -> Tensor:
    """The ``(n, m, m)`` diagonal blocks of a component-major CSR matrix ``(m·n, m·n)`` (entry
    ``(q·n + a, q'·n + a)`` is block ``a``'s ``(q, q')``; repeated entries are summed).

    Args:
        M: sparse CSR ``(m·n, m·n)``.
        n: number of nodes.
        m: unknowns per node.

    Returns:
        ``(n, m, m)`` dense blocks.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import block_csr, csr_diagonal_blocks
        >>> blocks = torch.randn(3, 2, 2, dtype=torch.float64)
        >>> M = block_csr(torch.arange(3), torch.arange(3), blocks, 3, 3)
        >>> torch.equal(csr_diagonal_blocks(M, 3, 2), blocks)
        True
    """
    if M.shape != (m * n, m * n):
        raise ValueError(f"csr_diagonal_blocks: M must be ({m * n}, {m * n}) for n={n}, m={m}, got {tuple(M.shape)}")
    crow, col, val = M.crow_indices(), M.col_indices().long(), M.values()
    row = torch.repeat_interleave(torch.arange(M.shape[0], device=val.device), crow[1:] - crow[:-1])
    on = (row % n) == (col % n)
    out = torch.zeros(n, m, m, dtype=val.dtype, device=val.device)
    return out.index_put_((row[on] % n, row[on] // n, col[on] // n), val[on], accumulate=True)
