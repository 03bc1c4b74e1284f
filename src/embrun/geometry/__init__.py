"""Shapes, meshes, signed distances and particle sampling of volumes and surfaces.

Modules: mesh (TriangleMesh, loaders, generators), sdf (signed distances, grids),
sampling (fluid and boundary particles), checks (scene geometry checks).
"""
