"""Arrays a compiled kernel uses without counting references to them.

numba counts the references to an array: every time a compiled function passes an array on, to a
helper (inlined or not), or takes one out of a tuple such as dynamics.Lanes, it increments and
later decrements the array's count (NRT_incref / NRT_decref, atomic instructions that also
drain the CPU's store buffer). In the lane loops, whose per-row helpers take a dozen arrays and
the 18 of Lanes, that counting was 45 % of the vector env's step and 22 % of ARS training (perf
on the running process: two instructions, `lock incq` and `lock decq`, held those shares of the
samples). `borrow(x)` is the same array (or tuple of arrays) with no owner attached, so that
numba's counting of it returns at once; the data, shape and strides are the same, so the
results are too.

A borrowed array does not keep its memory alive. A kernel borrows its own arguments (its caller
holds them for the whole call) and work arrays it allocated itself, which it then keeps alive
with `hold(owner)` after their last use; it never returns or stores a borrowed array.
"""

from __future__ import annotations

from numba.core import cgutils, errors, types
from numba.extending import intrinsic


def _borrowed_array(context, builder, array_type, value):
    src = context.make_array(array_type)(context, builder, value)
    dst = context.make_array(array_type)(context, builder)
    for name in ("parent", "nitems", "itemsize", "data", "shape", "strides"):
        setattr(dst, name, getattr(src, name))
    dst.meminfo = cgutils.get_null_value(dst.meminfo.type)
    return dst._getvalue()


@intrinsic
def borrow(typingctx, x):
    """x (an array, or a tuple or namedtuple of arrays) without its owner: the same type, data,
    shape and strides, and no reference counting (see the module's docstring for its lifetime)."""
    if isinstance(x, types.Array):

        def codegen(context, builder, signature, args):
            return _borrowed_array(context, builder, signature.args[0], args[0])

        return x(x), codegen
    if isinstance(x, types.BaseTuple) and all(isinstance(t, types.Array) for t in x):

        def codegen_tuple(context, builder, signature, args):
            tuple_type = signature.args[0]
            items = cgutils.unpack_tuple(builder, args[0], len(tuple_type))
            borrowed = [_borrowed_array(context, builder, t, v) for t, v in zip(tuple_type, items)]
            return context.make_tuple(builder, tuple_type, borrowed)

        return x(x), codegen_tuple
    raise errors.TypingError(f"borrow() takes an array or a tuple of arrays, not {x}")


@intrinsic
def hold(typingctx, x):
    """Nothing, at this point of the kernel: x (the owner of borrowed arrays) is alive until here."""

    def codegen(context, builder, signature, args):
        return context.get_dummy_value()

    return types.none(x), codegen
