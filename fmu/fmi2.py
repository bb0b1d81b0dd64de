"""One FMI 2.0 Co-Simulation instance of an FMU through ctypes alone, for the run path.

fmpy loads FMUs everywhere else (tests, ``fmu/bench.py``, ``simulate_fmu``), but
importing it costs about a seventh of ``flypend run``'s start-up: its package imports
attrs, its model-description classes and its simulation module, and parses
``modelDescription.xml`` with lxml. :class:`Fmi2Slave` does only what
:class:`~flypend.harness.core.plant.FmuPlant` needs, in the order fmpy's ``FMU2Slave``
does it: read ``modelDescription.xml`` from the archive (the standard library's XML
parser), unpack the one shared library for this platform into a private temporary
folder, load it, and call ``fmi2Instantiate`` (Co-Simulation, not visible, logging
off) with the caller's logger and the C library's ``calloc`` / ``free``.
:meth:`Fmi2Slave.free` calls ``fmi2FreeInstance`` and unloads the library, as fmpy's
``freeInstance`` does. Stdlib only, so that ``import flypend.fmu.fmi2`` is cheap.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from xml.etree import ElementTree

__all__ = ["CallbackLogger", "Fmi2Slave", "ModelDescription", "read_model_description"]

_PLATFORM = {"linux": ("linux64", ".so"), "darwin": ("darwin64", ".dylib")}

#: fmi2CallbackLogger(componentEnvironment, instanceName, status, category, message)
CallbackLogger = ctypes.CFUNCTYPE(
    None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p
)
_Allocate = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t)
_Free = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
_StepFinished = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int)


class _Callbacks(ctypes.Structure):  # fmi2CallbackFunctions
    _fields_ = [
        ("logger", CallbackLogger),
        ("allocateMemory", _Allocate),
        ("freeMemory", _Free),
        ("stepFinished", _StepFinished),
        ("componentEnvironment", ctypes.c_void_p),
    ]


@dataclass(frozen=True)
class ModelDescription:
    """What an instance needs from ``modelDescription.xml``.

    Attributes
    ----------
    guid : str
        The ``guid`` attribute, passed to ``fmi2Instantiate``.
    model_identifier : str or None
        The ``CoSimulation`` element's ``modelIdentifier`` (None: no Co-Simulation).
    variable_names : frozenset of str
        The ``name`` of every ``ScalarVariable``.
    """

    guid: str
    model_identifier: str | None
    variable_names: frozenset[str]


def read_model_description(fmu: zipfile.ZipFile, where: str) -> ModelDescription:
    """The description in the archive ``fmu`` (``where`` names it in errors).

    Raises
    ------
    ValueError
        No ``modelDescription.xml``, malformed XML, not FMI 2.0, or no ``guid``.
    """
    try:
        root = ElementTree.fromstring(fmu.read("modelDescription.xml"))
    except KeyError:
        raise ValueError(f"{where} has no modelDescription.xml") from None
    except ElementTree.ParseError as exc:
        raise ValueError(f"{where}: modelDescription.xml is not well-formed XML ({exc})") from None
    if root.tag != "fmiModelDescription" or root.get("fmiVersion") != "2.0":
        raise ValueError(f"{where} is not an FMI 2.0 FMU (fmiVersion {root.get('fmiVersion')!r})")
    guid = root.get("guid")
    if not guid:
        raise ValueError(f"{where}: modelDescription.xml has no guid")
    cs = root.find("CoSimulation")
    names = frozenset(v.get("name", "") for v in root.iterfind("ModelVariables/ScalarVariable"))
    return ModelDescription(guid, None if cs is None else cs.get("modelIdentifier"), names)


class Fmi2Slave:
    """An FMI 2.0 Co-Simulation instance of the FMU at ``fmu_path``.

    Parameters
    ----------
    fmu_path : Path
        The ``.fmu`` archive.
    instance_name : str
        The instance name the FMU shows in its log lines.
    logger : CallbackLogger
        The FMU's logger; the caller keeps it alive (this object holds it too).
    check : callable, optional
        Called with the :class:`ModelDescription` before anything is unpacked; raises
        to refuse the FMU.

    Attributes
    ----------
    description : ModelDescription
    dll : ctypes.CDLL
        The loaded library (bind the FMI functions on it).
    component : int
        The ``fmi2Component`` pointer.

    Raises
    ------
    ValueError
        A malformed FMU, no Co-Simulation, no binary for this platform, a refused
        ``check``, or ``fmi2Instantiate`` returning NULL.
    """

    def __init__(self, fmu_path: Path, instance_name: str, logger, check=None) -> None:  # noqa: ANN001
        where = str(fmu_path)
        if sys.platform not in _PLATFORM:
            raise ValueError(f"no FMI platform folder known for {sys.platform}")
        folder, suffix = _PLATFORM[sys.platform]
        with zipfile.ZipFile(fmu_path) as z:
            md = read_model_description(z, where)
            if md.model_identifier is None:
                raise ValueError(f"{where} has no Co-Simulation interface")
            if check is not None:
                check(md)
            member = f"binaries/{folder}/{md.model_identifier}{suffix}"
            if PurePosixPath(md.model_identifier).name != md.model_identifier:
                raise ValueError(f"{where}: modelIdentifier {md.model_identifier!r} is a path")
            self._tmpdir = tempfile.mkdtemp(prefix="flypend-plant-")  # 0700
            try:
                try:
                    info = z.getinfo(member)
                except KeyError:
                    raise ValueError(f"{where} has no {member}") from None
                library = Path(self._tmpdir, "binaries", folder, Path(member).name)
                library.parent.mkdir(parents=True)
                with z.open(info) as src, open(library, "wb") as dst:
                    shutil.copyfileobj(src, dst)
                self._load(md, library, instance_name, logger)
            except BaseException:
                shutil.rmtree(self._tmpdir, ignore_errors=True)
                raise
        self.description = md

    def _load(self, md: ModelDescription, library: Path, name: str, logger) -> None:  # noqa: ANN001
        libc = ctypes.CDLL(None)
        dlopen, dlerror = libc.dlopen, libc.dlerror
        dlopen.argtypes, dlopen.restype = [ctypes.c_char_p, ctypes.c_int], ctypes.c_void_p
        dlerror.argtypes, dlerror.restype = [], ctypes.c_char_p
        self._library = dlopen(os.fsencode(library), os.RTLD_NOW | os.RTLD_LOCAL)
        if not self._library:
            why = (dlerror() or b"unknown error").decode(errors="replace")
            raise ValueError(f"cannot load {library.name}: {why}")
        self.dll = ctypes.CDLL(str(library), handle=self._library)
        calloc, free = libc.calloc, libc.free
        calloc.argtypes, calloc.restype = [ctypes.c_size_t, ctypes.c_size_t], ctypes.c_void_p
        free.argtypes, free.restype = [ctypes.c_void_p], None
        self._callbacks = _Callbacks(logger, _Allocate(calloc), _Free(free))
        instantiate = self.dll.fmi2Instantiate
        instantiate.argtypes = [
            ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
            ctypes.POINTER(_Callbacks), ctypes.c_int, ctypes.c_int,
        ]  # fmt: skip
        instantiate.restype = ctypes.c_void_p
        resources = Path(self._tmpdir, "resources").as_uri()
        component = instantiate(
            name.encode(), 1, md.guid.encode(), resources.encode(),
            ctypes.byref(self._callbacks), 0, 0,
        )  # fmt: skip
        if not component:
            self._unload()
            raise ValueError(f"fmi2Instantiate of {md.model_identifier} failed")
        self.component: int = component

    def _unload(self) -> None:
        dlclose = ctypes.CDLL(None).dlclose
        dlclose.argtypes = [ctypes.c_void_p]
        dlclose(self._library)

    def free(self) -> None:
        """``fmi2FreeInstance``, unload the library and remove the unpacked files; the
        instance is unusable afterwards."""
        try:
            f = self.dll.fmi2FreeInstance
            f.argtypes, f.restype = [ctypes.c_void_p], None
            f(self.component)
            self._unload()
        finally:
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    @property
    def unpacked(self) -> str:
        """The private folder the library was unpacked into."""
        return self._tmpdir
