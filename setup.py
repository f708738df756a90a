"""The one compiled part of the package: the classical renderer's fused cost kernels
(`fadiv_cli/models/classic/_fused.c`). Optional: without a C compiler the install goes on and the
renderer runs its torch path (`fadiv_cli.models.classic.kernels.available()` is False)."""

import sys

from setuptools import Extension, setup

# IEEE float semantics kept (no -ffast-math, no contraction into FMA): the kernels follow the torch
# path's operations; only traps and errno, which they never use, are given up for vectorisation
FLAGS = [] if sys.platform == "win32" else ["-O3", "-ffp-contract=off", "-fno-trapping-math", "-fno-math-errno"]

setup(ext_modules=[Extension("fadiv_cli.models.classic._fused", ["fadiv_cli/models/classic/_fused.c"],
                             extra_compile_args=FLAGS, optional=True)])
