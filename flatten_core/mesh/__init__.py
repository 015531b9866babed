"""The input surface: the validated :class:`Mesh` (the one door in is
:meth:`Mesh.from_arrays`), its topology, and the file readers (:mod:`.io`)."""

from .base import Mesh, repair_arrays, triangle_areas, validate

__all__ = ["Mesh", "repair_arrays", "triangle_areas", "validate"]
