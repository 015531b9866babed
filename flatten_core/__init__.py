"""flatten_core: flatten disk-topology triangle meshes into planar patterns."""

from .errors import FlattenError, MeshError
from .mesh import Mesh
from .pipeline import FlattenOptions, FlattenResult, flatten, flatten_arrays

__all__ = ["FlattenError", "MeshError", "Mesh", "FlattenOptions", "FlattenResult", "flatten",
           "flatten_arrays"]
__version__ = "0.1.0"
