"""Calling MuJoCo's C API from compiled (numba) code, so that a run of physics steps needs
no Python per step; and the CPU's cycle counter, for the step's profile.

numba can call a ``ctypes`` function, but a ctypes object as a global defeats numba's
on-disk cache (its address changes per process) and as an argument costs ~10 us to unbox
per call. Instead the kernels receive plain integer addresses and call through them with
the small LLVM intrinsic below; the addresses are taken at import time from the very
``libmujoco`` that the ``mujoco`` package has loaded.

Limitation: MuJoCo's fatal errors (e.g. its arena running out) raise ``FatalError`` only
inside calls made through the bindings; through these addresses MuJoCo's default handler
prints the error and exits the process. Episode directories stay consistent (an
unfinished one keeps its hidden ``.partial`` name), and the vehicle models here need far
less than their arena (see ``fwavsim.vehicle.builder``).
"""

from __future__ import annotations

import ctypes
import os

import mujoco
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


def _libmujoco() -> ctypes.CDLL:
    """The ``libmujoco`` that the ``mujoco`` bindings loaded, never a second copy.

    ``RTLD_NOLOAD`` makes ``dlopen`` fail unless the library is already in the process;
    two copies would have separate globals and allocators and corrupt each other's data.
    """
    name = os.path.join(os.path.dirname(mujoco.__file__), f"libmujoco.so.{mujoco.__version__}")
    try:
        lib = ctypes.CDLL(name, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
    except OSError as exc:  # pragma: no cover - a wheel layout we do not know
        raise ImportError(f"the mujoco bindings' library {name} is not loaded: {exc}") from exc
    lib.mj_version.restype = ctypes.c_int
    if lib.mj_version() != mujoco.mj_version():  # pragma: no cover
        raise ImportError("libmujoco version differs from the mujoco bindings'")
    return lib


_LIB = _libmujoco()
MJ_STEP1 = ctypes.cast(_LIB.mj_step1, ctypes.c_void_p).value
MJ_STEP2 = ctypes.cast(_LIB.mj_step2, ctypes.c_void_p).value


@intrinsic
def call_model_data(typingctx, fn, model, data):
    """Call ``void fn(const mjModel*, mjData*)`` given integer addresses of all three."""

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr])
        target = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(target, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return types.void(types.int64, types.int64, types.int64), codegen


@intrinsic
def read_cycles(typingctx):
    """The CPU's cycle counter (LLVM ``readcyclecounter``: ``rdtsc`` on x86-64, a
    constant-rate counter; 0 where a target has none), for timing parts of a step in
    compiled code at ~10 ns a read, where a clock call would cost more than the parts."""

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
        return builder.call(fn, [])

    return types.int64(), codegen
