"""How every numba function of the simulation core is compiled: one set of options, so the batch
and the real-time vehicle run code built the same way (docs/architecture.md, "Compiled code").

``error_model="numpy"``: a float division by zero gives inf or NaN, as IEEE 754 says, instead of
numba's default check and ZeroDivisionError. A vehicle whose state goes non-finite is stopped by
the kernel's divergence check (``FAIL_DIVERGED``) and its batch flies on; the check's branches cost
time on every division. Every integer divisor in the kernels is at least 1.
"""

#: keyword arguments of ``numba.njit`` for the simulation core's functions
JIT_OPTIONS = {"cache": True, "error_model": "numpy"}
