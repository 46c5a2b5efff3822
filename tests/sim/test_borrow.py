"""sim.borrow: the same arrays without an owner, so that compiled kernels do not count references."""

from collections import namedtuple

import numba
import numpy as np
import pytest
from numba.core import types
from numba.extending import intrinsic

from arsquad.sim.borrow import borrow, hold


@intrinsic
def _meminfo_address(typingctx, a):
    """The address of a's owner (its meminfo) as an integer: 0 for an array with none."""

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.ptrtoint(ary.meminfo, context.get_value_type(types.intp))

    return types.intp(a), codegen


@numba.njit
def _owners(a):
    b = borrow(a)
    return _meminfo_address(a), _meminfo_address(b)


@numba.njit
def _write_through(a):
    b = borrow(a)
    for i in range(b.shape[0]):
        for j in range(b.shape[1]):
            b[i, j] = 10 * i + j
    return b.shape[0], b.shape[1], b.strides[0], b.strides[1]


Pair = namedtuple("Pair", ["x", "y"])


@numba.njit
def _tuple_sums(pair, mixed):
    p = borrow(pair)
    x, n = borrow(mixed)
    return p.x.sum() + p.y.sum(), x.sum() + n.sum(), _meminfo_address(p.x), _meminfo_address(n)


@numba.njit
def _own_work_array(n):
    owner = np.arange(n * 1.0)
    work = borrow(owner)
    total = 0.0
    for i in range(n):
        churn = np.full(n, -1.0)  # arrays of the same size come and go: freed memory would be reused
        work[i] *= 2.0
        total += work[i] + churn[i] + 1.0
    hold(owner)  # owner lives to here, so work's memory does
    return total


def test_borrowed_array_has_no_owner_and_the_same_data():
    a = np.zeros((3, 4))
    owner, borrowed = _owners(a)
    assert owner != 0 and borrowed == 0
    assert _write_through(a) == (3, 4, 32, 8)
    np.testing.assert_array_equal(a, 10 * np.arange(3)[:, None] + np.arange(4))


def test_borrowed_strided_view_keeps_its_strides():
    base = np.zeros((6, 8))
    view = base[::2, 1::3]  # not contiguous: every second row, every third column from 1
    assert _write_through(view) == (3, 3, 128, 24)
    np.testing.assert_array_equal(base[::2, 1::3], 10 * np.arange(3)[:, None] + np.arange(3))
    assert base[1].sum() == 0 and base[:, 0].sum() == 0  # nothing outside the view was written


def test_borrowed_tuples_namedtuples_and_mixed_dtypes():
    pair = Pair(np.arange(3.0), np.arange(4.0))
    mixed = (np.ones(5), np.arange(3, dtype=np.int64))
    sum_pair, sum_mixed, owner_x, owner_n = _tuple_sums(pair, mixed)
    assert (sum_pair, sum_mixed) == (9.0, 8.0)
    assert owner_x == 0 and owner_n == 0


def test_held_work_array():
    assert _own_work_array(100) == 2.0 * sum(range(100))


def test_borrow_of_something_else_is_a_typing_error():
    @numba.njit
    def bad(x):
        return borrow(x)

    with pytest.raises(numba.TypingError, match="takes an array or a tuple of arrays"):
        bad(1.0)
    with pytest.raises(numba.TypingError, match="takes an array or a tuple of arrays"):
        bad((np.ones(2), 3))
