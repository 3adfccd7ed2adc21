"""Where a result was computed: the platform, the CPU count and the versions of the libraries whose
arithmetic the results depend on. The network's predictions are deterministic for one machine and
these versions, not across them (OpenCV 4.14 and 5.1 on one machine gave different detections), so
caches of predictions are keyed on them and every benchmark records them."""
from __future__ import annotations

import os
import platform


def library_versions() -> dict:
    """The versions of numpy, OpenCV, torch, Mitsuba and Dr.Jit."""
    import cv2
    import drjit
    import mitsuba
    import numpy as np
    import torch

    return {"numpy": np.__version__, "opencv": cv2.__version__, "torch": torch.__version__,
            "mitsuba": mitsuba.__version__, "drjit": drjit.__version__}


def environment() -> dict:
    """The platform, Python, the CPU count and :func:`library_versions`."""
    return {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
            **library_versions()}
