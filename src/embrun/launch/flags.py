"""CPU compiler flags for the Warp modules whose hot loops are float sums over lists.

Warp compiles CPU kernels with strict IEEE semantics, so a loop that accumulates
``s += a[p] * b[index[p]]`` must add in order and cannot be vectorised. Modules that set
``wp.set_module_options({"cpu_compiler_flags": REASSOCIATE})`` let the compiler reorder
those sums (and ignore the sign of zero), which vectorises them with the CPU's SIMD units
(gathers included). NaN and infinity semantics are kept. Results differ from the strict
order by rounding only, and stay deterministic: the same kernel gives the same bits on
every run, split over any number of threads or not.
"""

from __future__ import annotations

import warp as wp

REASSOCIATE = (wp.config.cpu_compiler_flags or "-march=native") + " -mreassociate -fno-signed-zeros"
#: fused multiply-adds across statements (Warp's code puts each operation in its own
#: statement, so the default contraction within an expression never applies); the rounding
#: of a * b + c changes, as it does on CUDA, which contracts by default.
CONTRACT = (wp.config.cpu_compiler_flags or "-march=native") + " -ffp-contract=fast"
