"""Writers of flattening results into exchange formats (glTF binary so far).

Each writer takes plain arrays and returns bytes; none of them knows about HTTP or files.
"""

from .gltf import distortion_colors, flatten_result_glb, write_glb

__all__ = ["distortion_colors", "flatten_result_glb", "write_glb"]
