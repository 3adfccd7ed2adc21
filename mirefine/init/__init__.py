"""Initial poses from dense 2D-3D correspondences."""
from mirefine.init.pnp import PnPConfig, PnPResult, pnp_from_nocs

__all__ = ["PnPConfig", "PnPResult", "pnp_from_nocs"]
