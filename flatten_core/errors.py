"""Errors with a stable machine-readable ``code`` and a sentence a person can act on.

One base class, one small subclass per defect (the model is rio-tiler's ``errors.py``).
The service maps ``code`` to an HTTP status in one table; nothing here knows about HTTP.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "FlattenError",
    "MeshError",
    "InvalidArrayShape",
    "InvalidIndexBase",
    "EmptyMesh",
    "NonFiniteCoordinates",
    "CoordinatesOutOfRange",
    "CoordinatesImprecise",
    "IndexOutOfRange",
    "DegenerateFaces",
    "UnreferencedVertices",
    "DuplicateVertices",
    "NonManifoldEdges",
    "NonManifoldVertices",
    "SeveralComponents",
    "MeshClosed",
    "MeshNonOrientable",
    "MeshNotDisk",
    "InconsistentOrientation",
    "UnsupportedFormat",
    "UnreadableFile",
    "ExternalReference",
    "FileTooLarge",
    "MeshTooLarge",
    "InvalidOption",
    "SolverFailed",
    "ERROR_CLASSES",
]


class FlattenError(Exception):
    """Base of every error this library raises on purpose.

    Attributes
    ----------
    code : str
        Stable identifier a client can branch on (``mesh_not_disk``, ...).
    message : str
        One sentence saying what is wrong and what to do.
    details : dict
        Small JSON-serialisable facts (counts, first offending indices).
    """

    code = "flatten_error"

    def __init__(self, message: str, **details: Any) -> None:
        super().__init__(message)
        self.message = message
        self.details = details

    def to_dict(self) -> dict[str, Any]:
        """``{"code", "message", "details"}`` for JSON output."""
        return {"code": self.code, "message": self.message, "details": self.details}


class MeshError(FlattenError):
    """The input is not a mesh this library can flatten (a defect of the data)."""

    code = "mesh_error"


class InvalidArrayShape(MeshError):
    code = "invalid_array_shape"


class InvalidIndexBase(MeshError):
    code = "invalid_index_base"


class EmptyMesh(MeshError):
    code = "empty_mesh"


class NonFiniteCoordinates(MeshError):
    code = "non_finite_coordinates"


class CoordinatesOutOfRange(MeshError):
    """Coordinates so large, or a mesh so small, that squared lengths and cross products
    overflow or underflow a double (see ``TOL.max_coordinate`` / ``TOL.min_extent``)."""

    code = "coordinates_out_of_range"


class CoordinatesImprecise(MeshError):
    """The mesh sits so far from the origin, for its size, that its coordinates keep too
    few significant digits of its shape (see ``TOL.max_offset_ratio``)."""

    code = "coordinates_imprecise"


class IndexOutOfRange(MeshError):
    code = "index_out_of_range"


class DegenerateFaces(MeshError):
    code = "degenerate_faces"


class UnreferencedVertices(MeshError):
    code = "unreferenced_vertices"


class DuplicateVertices(MeshError):
    code = "duplicate_vertices"


class NonManifoldEdges(MeshError):
    code = "mesh_non_manifold_edge"


class NonManifoldVertices(MeshError):
    code = "mesh_non_manifold_vertex"


class SeveralComponents(MeshError):
    code = "mesh_several_components"


class MeshClosed(MeshError):
    code = "mesh_closed"


class MeshNonOrientable(MeshError):
    code = "mesh_non_orientable"


class MeshNotDisk(MeshError):
    code = "mesh_not_disk"


class InconsistentOrientation(MeshError):
    code = "mesh_inconsistent_orientation"


class UnsupportedFormat(FlattenError):
    code = "unsupported_format"


class UnreadableFile(FlattenError):
    code = "unreadable_file"


class ExternalReference(UnreadableFile):
    """A mesh file that refers to other files (a glTF buffer or image by ``uri``, an OBJ
    ``mtllib``): only the one file sent is read, never a path it names."""

    code = "external_reference"


class FileTooLarge(FlattenError):
    """A mesh file (after decompression) is larger than the reader was allowed to take."""

    code = "file_too_large"


class MeshTooLarge(FlattenError):
    """A mesh has, or a file declares, more vertices or faces than allowed."""

    code = "mesh_too_large"


class InvalidOption(FlattenError):
    code = "invalid_option"


class SolverFailed(FlattenError):
    code = "solver_failed"


#: Every concrete error class, keyed by its code (the service's status table uses it).
ERROR_CLASSES: dict[str, type[FlattenError]] = {
    cls.code: cls
    for cls in [
        FlattenError,
        MeshError,
        InvalidArrayShape,
        InvalidIndexBase,
        EmptyMesh,
        NonFiniteCoordinates,
        CoordinatesOutOfRange,
        CoordinatesImprecise,
        IndexOutOfRange,
        DegenerateFaces,
        UnreferencedVertices,
        DuplicateVertices,
        NonManifoldEdges,
        NonManifoldVertices,
        SeveralComponents,
        MeshClosed,
        MeshNonOrientable,
        MeshNotDisk,
        InconsistentOrientation,
        UnsupportedFormat,
        UnreadableFile,
        ExternalReference,
        FileTooLarge,
        MeshTooLarge,
        InvalidOption,
        SolverFailed,
    ]
}
