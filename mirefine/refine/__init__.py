"""Multi-view refinement of one object's pose (the paper's steps 3-5): initial poses, crops, the
start contest, the robust loss and the descent; view grouping and relative-pose noise.

    from mirefine.refine import MultiViewRefiner, RefineConfig, View
"""
from mirefine.refine.config import RefineConfig
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import RefineResult, View, views_from_arrays

__all__ = ["MultiViewRefiner", "RefineConfig", "RefineResult", "View", "views_from_arrays"]
