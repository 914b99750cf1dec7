"""Calling MuJoCo's C API from compiled (numba) code, so that a run of physics steps needs
no Python per step.

numba can call a ``ctypes`` function, but a ctypes object as a global defeats numba's
on-disk cache (its address changes per process) and as an argument costs ~10 us to unbox
per call. Instead the kernels receive plain integer addresses and call through them with
the small LLVM intrinsic below; the addresses are taken at import time from the very
``libmujoco`` that the ``mujoco`` package has loaded.
"""

from __future__ import annotations

import ctypes
import glob
import os

import mujoco
from llvmlite import ir
from numba import types
from numba.extending import intrinsic


def _libmujoco() -> ctypes.CDLL:
    folder = os.path.dirname(mujoco.__file__)
    candidates = sorted(glob.glob(os.path.join(folder, "libmujoco.so*")))
    if not candidates:  # pragma: no cover - wheels always ship it next to the bindings
        raise ImportError(f"libmujoco not found in {folder}")
    return ctypes.CDLL(candidates[0])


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
