"""Neural up-resing: a scene-flow network (PyTorch) that carries a low-resolution run onto the
shape a high-resolution run would have had, with children that bring it to HR particle counts.

- :mod:`~embrun.neural.data`: paired dataset items (LR frames t - 1 and t, targets, HR frame);
- :mod:`~embrun.neural.graph`: radius neighbour graphs from embrun's cell grid (Warp -> PyTorch);
- :mod:`~embrun.neural.layers`: continuous convolution, flow embedding, MLPs;
- :mod:`~embrun.neural.model`: the network, its model file;
- :mod:`~embrun.neural.loss`, :mod:`~embrun.neural.train`: the loss and the training loop;
- :mod:`~embrun.neural.upres`: inference as a Sequence post-process, temporally coherent;
- :mod:`~embrun.neural.baselines`: non-learned upsampling (naive, sub-lattice).

PyTorch is the optional extra ``neural``: nothing here is imported by ``import embrun`` or by
the simulation path, and :func:`embrun.neural.extra.require_torch` names the extra when torch
is missing. Import the modules themselves (``from embrun.neural.train import train``).
"""
