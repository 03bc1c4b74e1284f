"""CPU compiler flags for the Warp modules whose hot loops are float sums over lists.

Warp compiles CPU kernels with strict IEEE semantics, so a loop that accumulates
``s += a[p] * b[index[p]]`` must add in order and cannot be vectorised. Modules that set
``wp.set_module_options({"cpu_compiler_flags": REASSOCIATE})`` let the compiler reorder
those sums (and ignore the sign of zero), which vectorises them with the CPU's SIMD units
(gathers included). NaN and infinity semantics are kept. Results differ from the strict
order by rounding only, and stay deterministic: the same kernel gives the same bits on
every run, split over any number of threads or not. Measured on the 59k-particle dam break,
one core, together with component-plane gradient storage (see sph/fluid_neighbours.py):
the DFSPH divergence pass 2.16 ms against 5.5 ms, the pressure-apply pass 2.86 against 4.2.
"""

from __future__ import annotations

import warp as wp

REASSOCIATE = (wp.config.cpu_compiler_flags or "-march=native") + " -mreassociate -fno-signed-zeros"
#: fused multiply-adds across statements (Warp's code puts each operation in its own
#: statement, so the default contraction within an expression never applies); the rounding
#: of a * b + c changes, as it does on CUDA, which contracts by default. Measured on the
#: FLIP grid-to-particle pass with advection (64^3, 230k particles, one core): 24.1-24.3 ->
#: 21.7-22.3 ms.
CONTRACT = (wp.config.cpu_compiler_flags or "-march=native") + " -ffp-contract=fast"
