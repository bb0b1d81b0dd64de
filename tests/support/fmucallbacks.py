"""FMI 2.0 callbacks shared by the tests that drive the FMU through fmpy's FMU2Slave.

Alive for the whole session and without fmpy's process-wide logger proxy (which other
fmpy users in the same process re-point): the FMU's messages land, finished, in ``LOG``.
"""

import fmpy
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

LOG: list[str] = []


def _logger(env, instance, status, category, message):
    LOG.append(message.decode().replace("%%", "%"))


CALLBACKS = fmi2CallbackFunctions()
CALLBACKS.logger = fmi2CallbackLoggerTYPE(_logger)
CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
