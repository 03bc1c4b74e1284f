"""Imports every built-in solver so that it registers itself (see embrun.solver.register)."""

import importlib

for _module in ("embrun.sph.wcsph", "embrun.sph.dfsph", "embrun.grid.flip"):
    try:
        importlib.import_module(_module)
    except ModuleNotFoundError as e:  # a solver not built yet
        if e.name != _module:
            raise
