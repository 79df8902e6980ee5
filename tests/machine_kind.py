"""Which kernels this machine's numbers come from, for the tests that pin numbers exactly: the
setup (turbulence filters, observer matrices) runs on OpenBLAS, whose kernels are chosen by CPU
(or by ``OPENBLAS_CORETYPE``) and round a few sums differently, moving flown figures by about
1e-13 relative; numpy's SIMD level moves logged bits (docs/architecture.md, "Determinism")."""

from __future__ import annotations

import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS, so that it is inspected too)
from threadpoolctl import threadpool_info


def blas_architecture() -> str:
    """The OpenBLAS architecture numpy and scipy run (both must agree), e.g. ``Haswell``."""
    archs = {i.get("architecture") for i in threadpool_info() if i["internal_api"] == "openblas"}
    if len(archs) != 1:
        return "+".join(sorted(map(str, archs))) or "no OpenBLAS"
    return archs.pop()


def numpy_simd() -> str:
    """The highest SIMD level numpy dispatches to on this CPU, e.g. ``X86_V3`` (AVX2), or its
    baseline's last when it dispatches to none."""
    from numpy._core._multiarray_umath import (  # numpy's own record of its dispatch
        __cpu_baseline__,
        __cpu_dispatch__,
        __cpu_features__,
    )

    found = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    return (found or list(__cpu_baseline__) or ["none"])[-1]
