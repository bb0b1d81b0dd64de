"""The one thing pyproject.toml cannot declare stably: the optional C extension.

``flypend.controllers._kernels`` (controllers/_kernels.c) is the observer's RK2
propagation in C. It is optional: without a compiler the install goes on and the
observer runs its pure-Python kernels, which give the same floats.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "flypend.controllers._kernels",
            sources=["controllers/_kernels.c"],
            # IEEE doubles exactly as CPython computes them: no contraction into FMA
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        )
    ]
)
