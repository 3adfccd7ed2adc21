"""The optional C extension of the joint PnP's inner loops (everything else is in pyproject.toml).

``optional=True``: where no C compiler is found the build goes on without it and
``mirefine/init/kernels.py`` runs the numpy twins (docs/dependencies.md)."""
from setuptools import Extension, setup

setup(ext_modules=[Extension("mirefine.init._ckernels", ["mirefine/init/_ckernels.c"], optional=True,
                             extra_compile_args=["-O2", "-fno-fast-math", "-ffp-contract=off"])])
