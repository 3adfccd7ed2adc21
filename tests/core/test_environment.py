"""mirefine.core.environment: what results and prediction caches record about where they were made."""
from mirefine.core.environment import environment, library_versions


def test_library_versions_name_the_libraries_whose_arithmetic_matters():
    import cv2
    import numpy as np

    versions = library_versions()
    assert set(versions) == {"numpy", "opencv", "torch", "mitsuba", "drjit"}
    assert versions["numpy"] == np.__version__ and versions["opencv"] == cv2.__version__


def test_environment_adds_the_platform_and_the_cpu_count():
    env = environment()
    assert env["cpus"] >= 1 and env["python"].count(".") == 2 and env["platform"]
    assert {k: env[k] for k in library_versions()} == library_versions()
