"""Many runs as one job: ``wedge`` runs a scene for every combination of a few varied
values, each an ordinary run, as tasks on Ray (the ``batch`` extra)."""

from embrun.batch.samples import Sample, build_samples, parse_vary
from embrun.batch.wedge import WedgeResult, wedge

__all__ = ["Sample", "WedgeResult", "build_samples", "parse_vary", "wedge"]
