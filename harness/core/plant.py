"""The plant FMU as the co-simulation master drives it: fast, allocation-free stepping.

:class:`FmuPlant` loads ``FlyingPendulum.fmu`` (FMI 2.0 Co-Simulation) once through
fmpy and then talks to the shared library with raw ``fmi2SetReal`` / ``fmi2DoStep`` /
``fmi2GetReal`` calls on preallocated ctypes arrays: no per-step allocation, about
1-3 microseconds of Python overhead per call (see ``python -m flypend.fmu.bench``).

Between runs call :meth:`FmuPlant.reset`; the instance is never freed and
re-instantiated, because fmpy's ``freeInstance`` unloads the library.

All quantities are in the paper's frame O (z up) and body frame (x forward, y left,
z up); names, units and defaults are those of :mod:`flypend.fmu.spec`.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import functools
import gc
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from flypend.fmu import spec

try:  # the step's C path (harness/core/_cplant.c); optional, the ctypes path is its twin
    from . import _cplant
except ImportError:  # pragma: no cover - a build without a compiler
    _cplant = None

__all__ = ["COMPILED", "FmuPlant", "PlantError", "OUTPUT_NAMES", "describe"]

#: True if :meth:`FmuPlant.step_read` steps through the C helper by default
#: (``flypend.harness.core._cplant``: the same FMI calls): it is built and the
#: environment variable ``FLYPEND_NO_C_KERNELS`` is unset or empty.
COMPILED: bool = _cplant is not None and not os.environ.get("FLYPEND_NO_C_KERNELS")

#: The Real outputs in the order of :meth:`FmuPlant.read` (the spec's order).
OUTPUT_NAMES: tuple[str, ...] = tuple(v.name for v in spec.OUTPUTS if v.type == "Real")

_OK, _WARNING, _DISCARD, _ERROR, _FATAL = 0, 1, 2, 3, 4
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
_FMI2_TERMINATED = 3  # fmi2StatusKind fmi2Terminated
_FMI2_LAST_SUCCESSFUL_TIME = 2  # fmi2StatusKind fmi2LastSuccessfulTime
_PARAMETER_NAMES = tuple(v.name for v in spec.PARAMETERS)
_PUSH_INPUTS = (
    "pole_push_x", "pole_push_y", "pole_push_z", "pole_push_height",
    "vehicle_push_x", "vehicle_push_y", "vehicle_push_z",
)  # fmt: skip
_STATE_NAMES = tuple(v.name for v in spec.STATES)


def describe(unzipped: str | Path) -> tuple[str, str | None, frozenset[str]]:
    """The GUID, Co-Simulation model identifier (None if there is no Co-Simulation
    interface) and variable names of the extracted FMU in ``unzipped``, as fmpy's
    ``read_model_description`` reads them from its ``modelDescription.xml``.

    fmpy's reader (lxml, the description's classes: about 47 M instructions) runs once
    per description: what it gave is kept in
    ``$FLYPEND_CACHE/fmu-descriptions/<SHA-256 of modelDescription.xml>`` (lines: that
    key, the number of names, the GUID, ``=`` and the model identifier or ``-``, the
    names), the user's alone (:mod:`flypend.link.cache`), and taken from there for the
    same bytes. An entry that cannot be read, is not the user's, or whose key or
    number of lines is not its own is no entry: the description is read again and the
    entry rewritten. A folder that cannot be written only costs the next process the
    read. A description fmpy rejects is never cached, so it raises fmpy's error every
    time.
    """
    import hashlib

    from flypend.link.cache import cache_root, private_folder, read_trusted, write_atomic

    key = hashlib.sha256(Path(unzipped, "modelDescription.xml").read_bytes()).hexdigest()
    top = cache_root()
    entry = top / "fmu-descriptions" / key
    try:
        lines = (read_trusted(entry) or b"").decode("utf-8").split("\n")
        if len(lines) >= 5 and lines[0] == key and lines[1] == str(len(lines) - 5):
            cosim = lines[3][1:] if lines[3].startswith("=") else None
            return lines[2], cosim, frozenset(lines[4:-1])
    except (OSError, UnicodeDecodeError):  # not the user's, or unreadable: read again
        pass
    from fmpy import read_model_description

    md = read_model_description(str(unzipped))
    cosim = md.coSimulation.modelIdentifier if md.coSimulation is not None else None
    names = frozenset(v.name for v in md.modelVariables)
    cosim_field = "-" if cosim is None else f"={cosim}"
    fields = [key, str(len(names)), md.guid, cosim_field, *sorted(names)]
    if isinstance(md.guid, str) and not any("\n" in f for f in fields[1:]):
        with contextlib.suppress(OSError):  # an unwritable cache only costs the read
            private_folder(entry.parent, top=top)
            write_atomic(entry, "".join(f"{f}\n" for f in fields).encode())
    return md.guid, cosim, names


class PlantError(ValueError):
    """An FMI call failed; the message carries the FMU's own log lines.

    Attributes
    ----------
    function : str
        The FMI function, e.g. ``"fmi2ExitInitializationMode"``.
    status : int
        Its fmi2Status.
    log : tuple of str
        The FMU's log lines since the last successful call.
    """

    def __init__(self, function: str, status: int, log: tuple[str, ...]):
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        detail = "; ".join(log) if log else "no log message"
        super().__init__(f"{function} returned {label}: {detail}")
        self.function = function
        self.status = status
        self.log = log

    def __reduce__(self):  # picklable: a worker process sends it back to the sweep
        return (type(self), (self.function, self.status, self.log))


@functools.cache
def _array(ctype: type, n: int) -> type:
    """The ctypes array type ``ctype * n``, made once."""
    return ctype * n


class FmuPlant:
    """One instance of the plant FMU, instantiated once, reset between runs.

    Parameters
    ----------
    fmu_path : Path, optional
        The FMU. ``None`` builds it (or takes the cached build) with
        :func:`flypend.fmu.build.build_fmu`.
    instance_name : str
        FMI instance name, shown in log lines.

    Notes
    -----
    After construction the plant is initialised with the spec's defaults at t = 0,
    hovering at rest with the pendulum upright; call :meth:`reset` to change that.
    Typical loop::

        plant = FmuPlant()
        plant.reset({"mount_offset": 0.05}, {"r": 0.01})
        while plant.step_to(t_next):
            y = plant.read()          # reused array, see read()
            plant.set_command(wx, wy, wz, a)
    """

    # what _cplant.step reads and writes at every step, in slots (read at their offsets,
    # and by attribute access without a dict look-up); every other attribute in the
    # instance __dict__
    __slots__ = ("_terminated", "_time", "_cstep", "__dict__", "__weakref__")

    output_names: tuple[str, ...] = OUTPUT_NAMES

    def __init__(self, fmu_path: Path | None = None, instance_name: str = "plant") -> None:
        # The collector is off while fmpy is imported and the FMU loaded: they make many
        # objects and few cycles, which its collections would only walk again and again.
        collecting = gc.isenabled()
        gc.disable()
        try:
            self._load(fmu_path, instance_name)
        finally:
            if collecting:
                gc.enable()
        self._closed = False
        self._c = self._fmu.component
        dll = self._fmu.dll
        self._bind(dll)

        vr = spec.BY_NAME
        self._index = {n: i for i, n in enumerate(self.output_names)}
        n_out = len(self.output_names)
        self._out_vr = (ctypes.c_uint * n_out)(*(vr[n].vr for n in self.output_names))
        self._out_buf = (ctypes.c_double * n_out)()
        self._out = np.frombuffer(self._out_buf, dtype=np.float64)
        self._n_out = n_out
        self._cmd_vr = (ctypes.c_uint * 4)(
            *(vr[n].vr for n in ("omega_x_cmd", "omega_y_cmd", "omega_z_cmd", "a_cmd"))
        )
        self._cmd_buf = (ctypes.c_double * 4)()
        self._motor_vr = (ctypes.c_uint * 4)(*(vr[f"motor_{k}"].vr for k in range(1, 5)))
        self._motor_buf = (ctypes.c_double * 4)()
        self._wind_vr = (ctypes.c_uint * 3)(*(vr[f"wind_{a}"].vr for a in "xyz"))
        self._wind_buf = (ctypes.c_double * 3)()
        self._push_vr = (ctypes.c_uint * 7)(
            *(vr[n].vr for n in _PUSH_INPUTS),
        )
        self._push_buf = (ctypes.c_double * 7)()
        self._held_vr = (ctypes.c_uint * 1)(vr["pendulum_held"].vr)
        self._drop_vr = (ctypes.c_uint * 1)(vr["pendulum_dropped"].vr)
        self._bool_buf = (ctypes.c_int * 1)()
        self._one_real_vr = (ctypes.c_uint * 1)()
        self._one_real = (ctypes.c_double * 1)()
        self._one_bool_vr = (ctypes.c_uint * 1)()
        self._status_bool = ctypes.c_int()
        self._status_real = ctypes.c_double()
        self._time = 0.0
        self._terminated = False
        self._bind_hot(dll)
        self.reset()

    def _load(self, fmu_path: Path | None, instance_name: str) -> None:
        """Extract and instantiate the FMU through fmpy (its description checked)."""
        import fmpy
        from fmpy import extract
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        if fmu_path is None:
            from flypend.fmu.build import build_fmu

            fmu_path = build_fmu()
        fmu_path = Path(fmu_path)
        if not fmu_path.is_file():
            raise FileNotFoundError(f"no FMU at {fmu_path}")
        self._closed = True
        self._tmpdir = tempfile.mkdtemp(prefix="flypend-plant-")
        try:
            extract(str(fmu_path), self._tmpdir)
            guid, model_identifier, names = describe(self._tmpdir)
            if model_identifier is None:
                raise ValueError(f"{fmu_path} has no Co-Simulation interface")
            missing = [n for n in spec.BY_NAME if n not in names]
            if missing:
                raise ValueError(f"{fmu_path} lacks variables {missing}: built from another spec?")
            self._log: collections.deque[str] = collections.deque(maxlen=20)
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(self._on_log)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
            # No fmpy.logging.addLoggerProxy: it keeps ONE process-wide slot, so a second
            # plant or simulate_fmu would redirect (or dangle) this plant's log. The FMU
            # passes finished text with '%' doubled, which _on_log undoes.
            self._callbacks = cb  # keep the callbacks alive as long as the instance
            self._fmu = FMU2Slave(
                guid=guid,
                unzipDirectory=self._tmpdir,
                modelIdentifier=model_identifier,
                instanceName=instance_name,
            )
            self._fmu.instantiate(callbacks=cb, loggingOn=False)
        except BaseException:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            raise

    # ------------------------------------------------------------------ plumbing
    def _bind(self, dll: ctypes.CDLL) -> None:
        vp, u, d, sz, i = (
            ctypes.c_void_p,
            ctypes.c_uint,
            ctypes.c_double,
            ctypes.c_size_t,
            ctypes.c_int,
        )
        sigs = {
            "fmi2SetReal": [vp, ctypes.POINTER(u), sz, ctypes.POINTER(d)],
            "fmi2GetReal": [vp, ctypes.POINTER(u), sz, ctypes.POINTER(d)],
            "fmi2SetBoolean": [vp, ctypes.POINTER(u), sz, ctypes.POINTER(i)],
            "fmi2SetString": [vp, ctypes.POINTER(u), sz, ctypes.POINTER(ctypes.c_char_p)],
            "fmi2GetBoolean": [vp, ctypes.POINTER(u), sz, ctypes.POINTER(i)],
            "fmi2DoStep": [vp, d, d, i],
            "fmi2GetBooleanStatus": [vp, i, ctypes.POINTER(i)],
            "fmi2GetRealStatus": [vp, i, ctypes.POINTER(d)],
            "fmi2Reset": [vp],
            "fmi2SetupExperiment": [vp, i, d, d, i, d],
            "fmi2EnterInitializationMode": [vp],
            "fmi2ExitInitializationMode": [vp],
            "fmi2Terminate": [vp],
            "fmi2GetFMUstate": [vp, ctypes.POINTER(vp)],
            "fmi2SetFMUstate": [vp, vp],
            "fmi2FreeFMUstate": [vp, ctypes.POINTER(vp)],
            "fmi2SerializedFMUstateSize": [vp, vp, ctypes.POINTER(sz)],
            "fmi2SerializeFMUstate": [vp, vp, ctypes.c_char_p, sz],
            "fmi2DeSerializeFMUstate": [vp, ctypes.c_char_p, sz, ctypes.POINTER(vp)],
        }
        self._f = {}
        for name, argtypes in sigs.items():
            f = getattr(dll, name)
            f.argtypes = argtypes
            f.restype = ctypes.c_int
            self._f[name] = f
        self._set_bool = self._f["fmi2SetBoolean"]
        self._do_step = self._f["fmi2DoStep"]

    def _bind_hot(self, dll: ctypes.CDLL) -> None:
        # The per-step calls get their arguments built once, as ready ctypes objects
        # and without argtypes: converting an array against a POINTER argtype costs
        # about 0.5 us per argument and call. dll[name] is a new function object.
        vp, addr, size = ctypes.c_void_p, ctypes.addressof, ctypes.c_size_t
        c = vp(self._c)
        hot = {}
        for name in ("fmi2GetReal", "fmi2SetReal", "fmi2GetBoolean", "fmi2DoStep"):
            hot[name] = f = dll[name]
            f.restype = ctypes.c_int
        self._get_real_hot = hot["fmi2GetReal"]
        self._set_real_hot = hot["fmi2SetReal"]
        self._get_bool_hot = hot["fmi2GetBoolean"]
        # fmi2DoStep's two doubles as ready c_doubles, their values set at each step
        self._do_step_hot = hot["fmi2DoStep"]
        self._step_t, self._step_h = ctypes.c_double(), ctypes.c_double()
        self._step_args = (c, self._step_t, self._step_h, ctypes.c_int(1))
        self._read_args = (c, vp(addr(self._out_vr)), size(self._n_out), vp(addr(self._out_buf)))
        self._cmd_args = (c, vp(addr(self._cmd_vr)), size(4), vp(addr(self._cmd_buf)))
        self._drop_args = (c, vp(addr(self._drop_vr)), size(1), vp(addr(self._bool_buf)))
        self._motor_args = (c, vp(addr(self._motor_vr)), size(4), vp(addr(self._motor_buf)))
        self._wind_args = (c, vp(addr(self._wind_vr)), size(3), vp(addr(self._wind_buf)))
        #: step_read's C path: the FMI functions', the instance's and the output
        #: buffers' addresses (None: the ctypes path)
        self._cstep = None
        #: set_command's C path: fmi2SetReal's, the instance's and the command
        #: buffers' addresses (None: the ctypes path)
        self._cset = None
        #: step_read's C path as a function of (plant, t), for a caller's loop to step
        #: without step_read's frame: True (stepped and read), False (nothing called:
        #: ``t`` is not after :attr:`time`), else what to pass to :meth:`finish_step`
        #: (None: nothing called); None without the C helper (call :meth:`step_read`)
        self.fast_step = None
        if COMPILED:
            fn = ctypes.cast
            self._cstep = (
                fn(hot["fmi2DoStep"], vp).value,
                fn(hot["fmi2GetReal"], vp).value,
                self._c if isinstance(self._c, int) else vp(self._c).value,
                addr(self._out_vr),
                self._n_out,
                addr(self._out_buf),
            )
            self._cset = (
                fn(hot["fmi2SetReal"], vp).value,
                self._cstep[2],
                addr(self._cmd_vr),
                addr(self._cmd_buf),
            )
            self.fast_step = _cplant.step

    def _on_log(self, env, instance, status, category, message) -> None:  # noqa: ANN001
        text = message.decode("utf-8", "replace").replace("%%", "%") if message else ""
        self._log.append(text)

    def _error(self, name: str, status: int) -> PlantError:
        err = PlantError(name, status, tuple(self._log))
        self._log.clear()
        return err

    def _call(self, name: str, *args: object) -> int:
        self._log.clear()
        status = self._f[name](self._c, *args)
        if status > _WARNING:
            raise PlantError(name, status, tuple(self._log))
        return status

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("the plant is closed")

    # ------------------------------------------------------------------ public API
    def index(self, name: str) -> int:
        """Return the position of Real output ``name`` in :meth:`read`'s array.

        Raises
        ------
        KeyError
            Unknown name; the message lists the outputs.
        """
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(
                f"no Real output {name!r}; outputs: {', '.join(self.output_names)}"
            ) from None

    def reset(
        self,
        parameters: Mapping[str, float | bool] | None = None,
        start_values: Mapping[str, float] | None = None,
        t0: float = 0.0,
    ) -> None:
        """Reset to the spec's defaults, apply ``parameters`` and ``start_values``, initialise.

        Parameters
        ----------
        parameters : mapping, optional
            Parameter name -> value (Real parameters as float, ``terminate_on_drop``
            as bool, ``actuation`` as one of its choices), in the units of
            :mod:`flypend.fmu.spec`.
        start_values : mapping, optional
            State name -> start value (``x ... s_dot``, e.g. ``{"r": 0.01}``).
        t0 : float
            Start time [s].

        Raises
        ------
        ValueError
            An unknown or mistyped name (the message lists the known ones).
        PlantError
            The FMU refused a value; the message holds its log line naming the variable.
        """
        self._check_open()
        parameters = dict(parameters or {})
        start_values = dict(start_values or {})
        reals: list[tuple[int, float]] = []
        bools: list[tuple[int, bool]] = []
        strings: list[tuple[int, str]] = []
        for name, value in parameters.items():
            if name not in _PARAMETER_NAMES:
                raise ValueError(
                    f"unknown plant parameter {name!r}; parameters: {', '.join(_PARAMETER_NAMES)}"
                )
            var = spec.BY_NAME[name]
            if var.type == "String":
                if value not in (var.choices or ()):
                    choices = ", ".join(var.choices or ())
                    raise ValueError(f"parameter {name} is one of {choices}, got {value!r}")
                strings.append((var.vr, str(value)))
            elif var.type == "Boolean":
                if not isinstance(value, bool | np.bool_):
                    raise ValueError(f"parameter {name} is Boolean, got {value!r}")
                bools.append((var.vr, bool(value)))
            else:
                if isinstance(value, bool | np.bool_) or not isinstance(
                    value, int | float | np.number
                ):
                    raise ValueError(f"parameter {name} is Real [{var.unit}], got {value!r}")
                reals.append((var.vr, float(value)))
        for name, value in start_values.items():
            if name not in _STATE_NAMES:
                raise ValueError(f"unknown plant state {name!r}; states: {', '.join(_STATE_NAMES)}")
            if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.number):
                raise ValueError(f"start value {name} must be a number, got {value!r}")
            reals.append((spec.BY_NAME[name].vr, float(value)))

        self._call("fmi2Reset")
        self._terminated = False
        # one set call per type; the ctypes array types are made once per length (a new
        # type per call would be cyclic garbage that only a full collection frees)
        if reals:
            n = len(reals)
            self._call(
                "fmi2SetReal",
                _array(ctypes.c_uint, n)(*(v for v, _ in reals)),
                n,
                _array(ctypes.c_double, n)(*(x for _, x in reals)),
            )
        if bools:
            n = len(bools)
            self._call(
                "fmi2SetBoolean",
                _array(ctypes.c_uint, n)(*(v for v, _ in bools)),
                n,
                _array(ctypes.c_int, n)(*(int(x) for _, x in bools)),
            )
        if strings:
            n = len(strings)
            self._call(
                "fmi2SetString",
                _array(ctypes.c_uint, n)(*(v for v, _ in strings)),
                n,
                _array(ctypes.c_char_p, n)(*(x.encode() for _, x in strings)),
            )
        self._call("fmi2SetupExperiment", 0, 0.0, float(t0), 0, 0.0)
        self._call("fmi2EnterInitializationMode")
        self._call("fmi2ExitInitializationMode")
        self._time = float(t0)

    def set_command(self, omega_x: float, omega_y: float, omega_z: float, a: float) -> None:
        """Set the commanded body rates [rad/s] (body x, y, z) and thrust ``a`` [m/s^2].

        Held constant (zero-order hold) until the next call.
        """
        cs = self._cset
        if cs is not None:  # the same buffer and fmi2SetReal call in C
            if _cplant.set_real(*cs, omega_x, omega_y, omega_z, a) > _WARNING:
                raise self._error("fmi2SetReal", _ERROR)
            return
        b = self._cmd_buf
        b[0] = omega_x
        b[1] = omega_y
        b[2] = omega_z
        b[3] = a
        if self._set_real_hot(*self._cmd_args) > _WARNING:
            raise self._error("fmi2SetReal", _ERROR)

    def set_motors(self, m1: float, m2: float, m3: float, m4: float) -> None:
        """Set the four motor commands in [0, 1] (``motors`` actuation; the FMU's motor
        order, :mod:`flypend.fmu.spec`). Held constant until the next call."""
        b = self._motor_buf
        b[0] = m1
        b[1] = m2
        b[2] = m3
        b[3] = m4
        if self._set_real_hot(*self._motor_args) > _WARNING:
            raise self._error("fmi2SetReal", _ERROR)

    def set_wind(self, wx: float, wy: float, wz: float) -> None:
        """Set the wind velocity [m/s] in O (inputs ``wind_x/y/z``; they act with the
        parameter ``air``). Held constant until the next call."""
        b = self._wind_buf
        b[0] = wx
        b[1] = wy
        b[2] = wz
        if self._set_real_hot(*self._wind_args) > _WARNING:
            raise self._error("fmi2SetReal", _ERROR)

    def set_push(
        self,
        pole: tuple[float, float, float] = (0.0, 0.0, 0.0),
        height: float = 0.0,
        vehicle: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Set the push forces [N] in O: ``pole`` at ``height`` [m] along the tube from
        its base, ``vehicle`` at its centre of mass. Held until the next call (zeros:
        no push)."""
        b = self._push_buf
        b[0], b[1], b[2] = pole
        b[3] = height
        b[4], b[5], b[6] = vehicle
        self._call("fmi2SetReal", self._push_vr, 7, b)

    def set_held(self, held: bool) -> None:
        """Hold (True) or release (False) the pendulum: held, r and s stay fixed."""
        self._bool_buf[0] = 1 if held else 0
        if self._set_bool(self._c, self._held_vr, 1, self._bool_buf) > _WARNING:
            raise self._error("fmi2SetBoolean", _ERROR)

    def step_to(self, t: float) -> bool:
        """Advance the plant to time ``t`` [s] (> the current time).

        Returns
        -------
        bool
            True, or False once the FMU terminated at a pendulum drop (with
            ``terminate_on_drop``); :attr:`time` is then the drop time and further
            calls return False without stepping.
        """
        if self._terminated:
            return False
        h = t - self._time
        if not h > 0.0:
            raise ValueError(f"step_to({t!r}): must be after the current time {self._time!r}")
        self._step_t.value = self._time
        self._step_h.value = h
        return self._stepped(self._do_step_hot(*self._step_args), t)

    def _stepped(self, status: int, t: float) -> bool:
        """What :meth:`step_to` returns after fmi2DoStep returned ``status`` on a step
        to ``t`` [s]."""
        if status == _OK:
            self._time = t
            return True
        if status == _DISCARD:
            f = self._f["fmi2GetBooleanStatus"]
            if f(self._c, _FMI2_TERMINATED, ctypes.byref(self._status_bool)) == _OK and (
                self._status_bool.value
            ):
                g = self._f["fmi2GetRealStatus"]
                g(self._c, _FMI2_LAST_SUCCESSFUL_TIME, ctypes.byref(self._status_real))
                self._time = self._status_real.value
                self._terminated = True
                self._log.clear()
                return False
        raise self._error("fmi2DoStep", status)

    def step_read(self, t: float) -> bool:
        """:meth:`step_to` ``t`` [s], then the outputs into the array :meth:`read` returns
        (also after a terminating drop: the outputs at the drop time). Returns what
        :meth:`step_to` returns."""
        r = _cplant.step(self, t) if self._cstep is not None else None
        if r is True:
            return True
        return self.finish_step(r, t)

    def finish_step(self, r: tuple[int, int] | bool | None, t: float) -> bool:
        """:meth:`step_read` ``t`` [s] after its C path (:attr:`fast_step`) gave ``r``
        (anything but True): None or False, it called nothing (the ctypes path steps,
        its twin; False: ``t`` is not after :attr:`time`, which it refuses); else
        fmi2DoStep's and fmi2GetReal's statuses (a terminating drop, or an error with
        the FMU's log)."""
        if r:
            if r[0] == _OK:
                self._time = t
                raise self._error("fmi2GetReal", _ERROR)
            ok = self._stepped(r[0], t)  # a terminating drop, or it raises
        else:
            ok = self.step_to(t)
        if self._get_real_hot(*self._read_args) > _WARNING:
            raise self._error("fmi2GetReal", _ERROR)
        return ok

    def read(self) -> np.ndarray:
        """Return all Real outputs, in :attr:`output_names` order, at the current time.

        The returned array is the SAME array on every call, overwritten in place:
        copy it (``plant.read().copy()``) to keep a value.
        """
        if self._get_real_hot(*self._read_args) > _WARNING:
            raise self._error("fmi2GetReal", _ERROR)
        return self._out

    def get(self, name: str) -> float | bool:
        """Return one variable of any causality by name (slow path, for tests and logs)."""
        try:
            var = spec.BY_NAME[name]
        except KeyError:
            raise KeyError(f"no FMU variable {name!r}; known: {', '.join(spec.BY_NAME)}") from None
        if var.type == "Boolean":
            self._one_bool_vr[0] = var.vr
            self._call("fmi2GetBoolean", self._one_bool_vr, 1, self._bool_buf)
            return bool(self._bool_buf[0])
        self._one_real_vr[0] = var.vr
        self._call("fmi2GetReal", self._one_real_vr, 1, self._one_real)
        return float(self._one_real[0])

    @property
    def time(self) -> float:
        """Current plant time [s]; the drop time after a terminating drop."""
        return self._time

    @property
    def dropped(self) -> bool:
        """True once the pendulum has fallen off (latched until :meth:`reset`)."""
        self._get_bool_hot(*self._drop_args)
        return bool(self._bool_buf[0])

    @property
    def terminated(self) -> bool:
        """True once the FMU stopped at a drop (fmi2Terminated)."""
        return self._terminated

    def snapshot(self) -> bytes:
        """Return the whole FMU state, serialised (fmi2SerializeFMUstate)."""
        self._check_open()
        st = ctypes.c_void_p()
        self._call("fmi2GetFMUstate", ctypes.byref(st))
        try:
            size = ctypes.c_size_t()
            self._call("fmi2SerializedFMUstateSize", st, ctypes.byref(size))
            buf = ctypes.create_string_buffer(size.value)
            self._call("fmi2SerializeFMUstate", st, buf, size.value)
        finally:
            self._f["fmi2FreeFMUstate"](self._c, ctypes.byref(st))
        return bytes(buf.raw) + np.float64(self._time).tobytes() + bytes([self._terminated])

    def restore(self, blob: bytes) -> None:
        """Restore a state from :meth:`snapshot` (of this FMU build)."""
        self._check_open()
        if len(blob) < 10:
            raise ValueError("not a plant snapshot")
        data, t, term = blob[:-9], float(np.frombuffer(blob[-9:-1])[0]), bool(blob[-1])
        st = ctypes.c_void_p()
        self._call("fmi2DeSerializeFMUstate", data, len(data), ctypes.byref(st))
        try:
            self._call("fmi2SetFMUstate", st)
        finally:
            self._f["fmi2FreeFMUstate"](self._c, ctypes.byref(st))
        self._time = t
        self._terminated = term

    def close(self) -> None:
        """Free the instance and unload the library. The plant is unusable afterwards."""
        if self._closed:
            return
        self._closed = True
        try:
            self._fmu.freeInstance()
        finally:
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # unload nothing here: freeing from a finaliser can race with other users
        if not getattr(self, "_closed", True):
            shutil.rmtree(getattr(self, "_tmpdir", ""), ignore_errors=True)
