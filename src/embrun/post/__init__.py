"""Post-processes: a Sequence in, frame by frame, to a new Sequence or a folder of files
(surface meshes; next: splash upsampling, up-resing). The base is :mod:`embrun.post.base`."""
