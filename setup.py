"""The one thing pyproject.toml cannot declare stably: the optional C extensions.

``flypend.controllers._kernels`` (controllers/_kernels.c) is the observer's RK2
propagation in C; ``flypend.link._cwire`` (link/_cwire.c) the link ends' datagram path
and high-rate frames; ``flypend.link._cradio`` (link/_cradio.c) a plain FIFO radio
channel's queue, send and pop; ``flypend.harness.core._cplant`` (harness/core/_cplant.c)
the plant's step and output read in one call, and the vehicle side's event loop. All are
optional: without a compiler the install goes on and the pure-Python twins run, which give
the same floats and bytes.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "flypend.controllers._kernels",
            sources=["controllers/_kernels.c"],
            depends=["controllers/_slots.h"],
            # IEEE doubles exactly as CPython computes them: no contraction into FMA
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        ),
        Extension(
            "flypend.link._cwire",
            sources=["link/_cwire.c"],
            depends=["link/_attr.h"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        ),
        Extension(
            "flypend.link._cradio",
            sources=["link/_cradio.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        ),
        Extension(
            "flypend.harness.core._cplant",
            sources=["harness/core/_cplant.c"],
            # _slots.h and _attr.h (harness builds on controllers and link)
            include_dirs=["controllers", "link"],
            depends=["controllers/_slots.h", "link/_attr.h"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        ),
    ]
)
