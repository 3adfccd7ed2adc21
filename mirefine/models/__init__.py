"""Object models: the triangle mesh with its units, the full model's box (which defines NOCS), the
diameter, decimation, and the object's symmetries."""
from mirefine.models.object_model import (
    DEFAULT_FACE_COUNT,
    ObjectModel,
    default_model,
    load_model,
    model_from_arrays,
)

__all__ = ["DEFAULT_FACE_COUNT", "ObjectModel", "default_model", "load_model", "model_from_arrays"]
