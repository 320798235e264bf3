"""The CPU code paths herdflow's numbers come from, the same on every x86-64-v3 machine.

numpy, its OpenBLAS, and torch's ATen, MKL and oneDNN each pick kernels for the CPU they
find (AVX2, AVX-512, ...), and those kernels round differently: on this project's 2-core
AVX2 machine numpy's float32 ``sin``/``cos``/``exp``/``log`` and float64 ``tanh`` give
other bits than its x86-64-v2 baseline, OpenBLAS's ``dot``/``matmul`` other bits on another
core type, and torch's kernels another trained model (docs/reproducibility.md). An AVX-512
machine adds numpy's SVML float64 ``sin``/``cos``/``arctan2``/``exp``/``log``.

:data:`PINS` names each library's x86-64-v3 path (AVX2 and FMA), and
:func:`pin_cpu_paths` sets them in the environment, where each library reads its choice
once, when it loads. herdflow's package ``__init__`` calls it before anything else, so
every entry point (the ``herdflow`` command, the stages, the tests, a user's ``import
herdflow``) runs the same kernels; worker processes inherit the environment. Setting ``HERDFLOW_HOST_KERNELS=1``
leaves the host's kernels in place: faster on some machines, not the same numbers.

numba's compiled kernels need no pin: they use no fast-math, so LLVM may not reorder or
fuse their floating-point operations on any CPU, and the dispatch test
(tests/test_cpu_paths.py, its variant marked slow) runs them also with ``NUMBA_CPU_NAME=generic``.

What is not pinned: glibc's libm (numpy's float64 ``sin``/``cos``/``exp``/``log``/``arctan2``
on the baseline path, numba's ``math`` calls) picks an FMA variant on CPUs with FMA and
another on CPUs without, which differ by one unit in the last place on about 0.07 % of
arguments (measured with glibc 2.36). Every x86-64-v3 CPU (AVX2 and FMA: Intel since
Haswell, AMD since Zen) takes the FMA variant; :func:`pin_cpu_paths` warns on a CPU that
is not one. Nothing here imports numpy or torch.
"""

from __future__ import annotations

import os
import platform
import sys
import warnings

# Set to 1 to keep the host's kernels (the numbers then depend on the CPU).
HOST_KERNELS_VARIABLE = "HERDFLOW_HOST_KERNELS"

# Each library's x86-64-v3 path (AVX2 and FMA), read by the library when it loads: on an
# AVX-512 machine the AVX2 kernels, on this project's AVX2 machines the ones they pick anyway
# (the baseline paths cost the learner a third of its speed: docs/reproducibility.md).
PINS: dict[str, str] = {
    # numpy 2.4's dispatch targets above x86-64-v3 (the AVX-512 families, with SVML's float64 sin/cos/exp/log).
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    # numpy's OpenBLAS: the Haswell (AVX2) kernels, not SkylakeX's or Zen's own choice.
    "OPENBLAS_CORETYPE": "Haswell",
    # torch's own vectorised kernels (elementwise, reductions, random draws): the AVX2 build.
    "ATEN_CPU_CAPABILITY": "avx2",
    # MKL (torch's matrix products): its conditional-numerical-reproducibility AVX2 branch, the same
    # bits on every AVX2 CPU, and STRICT: the same bits at any thread count. Intel's conditions add
    # no dynamic thread counts.
    "MKL_CBWR": "AVX2,STRICT",
    "MKL_DYNAMIC": "FALSE",
    "OMP_DYNAMIC": "FALSE",
    # oneDNN (torch's convolutions, the frames learner): at most AVX2.
    "ONEDNN_MAX_CPU_ISA": "AVX2",
}

# The libraries that read PINS when they load, by module name.
PINNED_LIBRARIES = ("numpy", "torch")


class CpuPathsWarning(UserWarning):
    """A library that :data:`PINS` concerns was loaded before herdflow pinned it."""


def host_kernels_kept() -> bool:
    """Whether the user asked for the host's kernels (``HERDFLOW_HOST_KERNELS=1``)."""
    return os.environ.get(HOST_KERNELS_VARIABLE, "") not in ("", "0")


def _cpu_flags(cpuinfo: str) -> set[str]:
    try:
        with open(cpuinfo) as stream:
            return set(next((line.split(":", 1)[1].split() for line in stream if line.startswith("flags")), []))
    except OSError:
        return set()


def native_bfloat16(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether torch's CPU kernels may run bfloat16 natively here: the CPU has AVX512-BF16 or
    AMX, and the host's kernels are kept (:data:`PINS` caps oneDNN and ATen at AVX2, where
    bfloat16 is emulated: the frames learner's step ran 10 times slower than in float32).

    :param cpuinfo: the kernel's CPU description (Linux); elsewhere the answer is False
    """
    if not host_kernels_kept():
        return False
    return bool({"avx512_bf16", "amx_bf16"} & _cpu_flags(cpuinfo))


def same_libm_as_x86_64_v3(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether this machine runs glibc's libm variants of an x86-64-v3 CPU (AVX2 and FMA).

    :param cpuinfo: the kernel's CPU description (Linux); elsewhere the answer is False
    """
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    return {"avx2", "fma"} <= _cpu_flags(cpuinfo)


def pin_cpu_paths() -> dict[str, str]:
    """Put :data:`PINS` in ``os.environ`` (each overriding what was there), unless the host's
    kernels were asked for; warn if numpy or torch loaded before, since they keep the paths
    they chose then.

    :returns: the variables set (empty when the host's kernels are kept)
    """
    if host_kernels_kept():
        return {}
    early = [
        name
        for name in PINNED_LIBRARIES
        if name in sys.modules and any(os.environ.get(k) != v for k, v in PINS.items())
    ]
    os.environ.update(PINS)
    if not same_libm_as_x86_64_v3():
        warnings.warn(
            f"this is no x86-64 CPU with AVX2 and FMA ({platform.machine()}): its math library rounds some "
            "results differently, so herdflow's numbers will differ from those of such machines",
            CpuPathsWarning,
            stacklevel=3,
        )
    if early:
        warnings.warn(
            f"{' and '.join(early)} loaded before herdflow, on the host's CPU paths: import herdflow first "
            f"for the numbers of every other machine (or set {HOST_KERNELS_VARIABLE}=1 to keep the host's)",
            CpuPathsWarning,
            stacklevel=3,
        )
    return dict(PINS)
