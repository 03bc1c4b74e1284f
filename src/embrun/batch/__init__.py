"""Many runs as one job on Ray (the ``batch`` extra): ``wedge`` runs a scene for every
combination of a few varied values; ``make_dataset`` makes paired low/high-resolution runs of
sampled scenes with the correspondence between each pair (``load_dataset`` reads one)."""

from embrun.batch.samples import Sample, build_samples, parse_vary
from embrun.batch.wedge import WedgeResult, wedge

__all__ = ["Sample", "WedgeResult", "build_samples", "parse_vary", "wedge"]
