"""One place for the kernel compiler's settings.

fastmath without 'nnan'/'ninf': the kernel relies on NaN meaning "no voltage
override" and on NaN checks in the safety path, which full fastmath would
silently delete. Without 'reassoc' either: reassociation is decided per compiled
instance, so the same variant came out a last bit apart in a batch's block and in a
single device's block, and a study cut into chunks no longer equalled one batch
(tests/sweep/test_engine.py); without it a variant's numbers do not depend on its
block (docs/simulation.md gives the cost). error_model='numpy' removes Python's
division-by-zero checks from the hot loop (they block vectorisation). ``cache=True`` keeps the CLI's
cold start to the cost of loading cached machine code.
"""

from functools import partial

from numba import njit

FASTMATH = frozenset({"nsz", "arcp", "contract", "afn"})

kernel = partial(njit, fastmath=set(FASTMATH), cache=True, error_model="numpy")
inline_kernel = partial(njit, inline="always", fastmath=set(FASTMATH), cache=True,
                        error_model="numpy")


def _make_sqrt():
    """``sqrt`` as the LLVM intrinsic.

    Without 'nnan' in the fastmath set, LLVM keeps ``math.sqrt`` as a call to the
    C library (which may set errno), and that call blocks vectorisation. The
    intrinsic (one vsqrtpd per vector) gives the same IEEE result, NaN for x < 0.
    Under NUMBA_DISABLE_JIT it is plain Python with the same NaN convention.
    """
    import math

    from numba import config

    if config.DISABLE_JIT:
        def fsqrt(x):
            return math.sqrt(x) if x >= 0.0 else math.nan

        return fsqrt

    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def _llvm_sqrt(typingctx, x):
        if not isinstance(x, types.Float):
            return None
        sig = x(x)

        def codegen(context, builder, signature, args):
            lty = context.get_value_type(signature.return_type)
            fn = builder.module.declare_intrinsic("llvm.sqrt", [lty])
            return builder.call(fn, [args[0]])

        return sig, codegen

    @inline_kernel
    def fsqrt(x):
        return _llvm_sqrt(x)

    return fsqrt


fsqrt = _make_sqrt()


def _make_select():
    """``select(c, a, b)``: ``a if c else b`` as one LLVM ``select``, no branch.

    A Python conditional expression becomes branches in numba's IR; an array
    that is live across them keeps reference-count calls inside the loop when
    the loop vectoriser runs, and those calls block it. Both operands are
    evaluated (they must be cheap and side-effect free).
    """
    from numba import config

    if config.DISABLE_JIT:
        def select(c, a, b):
            return a if c else b

        return select

    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def _llvm_select(typingctx, c, a, b):
        if not isinstance(c, types.Boolean):
            return None
        ty = typingctx.unify_types(a, b)
        if not isinstance(ty, (types.Float, types.Integer)):
            return None
        sig = ty(c, a, b)

        def codegen(context, builder, signature, args):
            cv, av, bv = args
            av = context.cast(builder, av, signature.args[1], signature.return_type)
            bv = context.cast(builder, bv, signature.args[2], signature.return_type)
            cv = context.cast(builder, cv, signature.args[0], types.boolean)
            if cv.type.width != 1:
                cv = builder.trunc(cv, ir.IntType(1))
            return builder.select(cv, av, bv)

        from llvmlite import ir

        return sig, codegen

    @inline_kernel
    def select(c, a, b):
        return _llvm_select(c, a, b)

    return select


select = _make_select()


def _make_f64_at():
    """``f64_at(address, shape)``: the C-ordered float64 array of ``shape`` at memory
    ``address`` (an int), a view without a reference count or a copy.

    A Python call passes an int to a kernel in a fraction of what an array costs (an
    array argument is unboxed through NumPy's C API and wrapped in a freshly allocated
    reference-counted record, which is freed at the return). The caller keeps the
    array alive and checks its dtype, layout and size before it hands over the
    address (:class:`palpsim.control.ForceController`). Under NUMBA_DISABLE_JIT it is
    a NumPy view of the same memory.
    """
    from numba import config

    if config.DISABLE_JIT:
        import ctypes

        import numpy as np

        def f64_at(address, shape):
            return np.ctypeslib.as_array(
                ctypes.cast(address, ctypes.POINTER(ctypes.c_double)), shape=shape)

        return f64_at

    from numba import carray, types
    from numba.extending import intrinsic

    @intrinsic
    def _f64_pointer(typingctx, address):
        if not isinstance(address, types.Integer):
            return None
        sig = types.CPointer(types.float64)(address)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

        return sig, codegen

    @inline_kernel
    def f64_at(address, shape):
        return carray(_f64_pointer(address), shape)

    return f64_at


f64_at = _make_f64_at()
