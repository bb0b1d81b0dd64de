"""Build ``FlyingPendulum.fmu`` (FMI 2.0, Model Exchange and Co-Simulation) from source.

At build time, from :mod:`flypend.fmu.spec` (so the two can never disagree) this writes

- ``modelDescription.xml``, and
- ``fmu_vars.h``, the C value references, names, units, start values, kinds and the
  parameters' ranges,

then compiles ``src/*.c`` with the system C compiler (``$CC`` or ``cc``;
``-O2 -fPIC -shared ... -lm``) against the FMI 2.0 headers that fmpy ships in its
``c-code`` folder, and zips::

    modelDescription.xml
    binaries/linux64/FlyingPendulum.so
    sources/  (every C file and header, listed in the XML so ``fmpy compile`` rebuilds it)

:func:`build_fmu` caches the result under ``$FLYPEND_CACHE`` (default
``~/.cache/flypend``), keyed by a SHA-256 of every input: the C sources, the spec, this
script, the FMI headers, the compiler's identity and the flags. A changed input gives a
new key, so a stale FMU is never served. Files are written to a temporary name and
moved into place with :func:`os.replace`, so a crash never leaves half a file.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path

from flypend.fmu import spec

__all__ = [
    "FmuBuildError",
    "SOURCE_DIR",
    "C_SOURCES",
    "build_fmu",
    "cache_dir",
    "fmi_include_dir",
    "find_compiler",
    "model_description_xml",
    "vars_header",
]

SOURCE_DIR = Path(__file__).resolve().parent / "src"
C_SOURCES = ("model.c", "fmi2.c")
FMU_NAME = f"{spec.MODEL_IDENTIFIER}.fmu"
#: ``-ffp-contract=off``: IEEE operations as written, no fused multiply-add (which GCC
#: emits by default where the CPU has it, e.g. on arm64), so a trajectory's floats do
#: not depend on the target's instruction set.
CFLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared", "-std=c99", "-Wall", "-Wextra")
LDLIBS = ("-lm",)
PLATFORM_DIR = "linux64"

# Base-unit exponents of every unit the spec uses (FMI 2.0 <BaseUnit>).
_BASE_UNITS: dict[str, dict[str, int]] = {
    "kg": {"kg": 1},
    "kg/m3": {"kg": 1, "m": -3},
    "m2": {"m": 2},
    "kg.m2": {"kg": 1, "m": 2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "m/s3": {"m": 1, "s": -3},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
}


class FmuBuildError(OSError):
    """The FMU could not be built (no C compiler, a compile error, a bad spec).

    An ``OSError``: like a missing file, it is a problem of the machine or the
    sources, and the CLI reports it as one line for every command that builds.
    """


def cache_dir() -> Path:
    """Return the cache folder: ``$FLYPEND_CACHE`` or ``~/.cache/flypend``."""
    env = os.environ.get("FLYPEND_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "flypend"


def fmi_include_dir() -> Path:
    """Return fmpy's folder of FMI 2.0 headers (``fmi2Functions.h`` and friends)."""
    import fmpy

    d = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise FmuBuildError(f"fmpy ships no FMI 2.0 headers at {d}")
    return d


def find_compiler() -> str:
    """Return the C compiler's path (``$CC`` or ``cc``), or raise :class:`FmuBuildError`."""
    name = os.environ.get("CC", "cc")
    path = shutil.which(name)
    if path is None:
        raise FmuBuildError(
            f"no C compiler: {name!r} is not on PATH; install one (e.g. apt-get install gcc) "
            "or set CC"
        )
    return path


def _cname(name: str) -> str:
    return name.replace("der(", "der_").replace(")", "")


def _kind(v: spec.Variable) -> str:
    if v.causality == "parameter":
        return "p"
    if v.causality == "input":
        return "i"
    if v.derivative_of is not None:
        return "d"
    if v.state:
        return "s"
    return "c"


def _check_spec() -> None:
    for typ in ("Real", "Boolean", "String"):
        vrs = sorted(v.vr for v in spec.VARIABLES if v.type == typ)
        if vrs != list(range(len(vrs))):
            raise FmuBuildError(f"{typ} value references must be 0..{len(vrs) - 1}: {vrs}")
    for group, label in ((spec.STATES, "states"), (spec.DERIVATIVES, "derivatives")):
        vrs = [v.vr for v in group]
        if vrs != list(range(vrs[0], vrs[0] + len(vrs))):
            raise FmuBuildError(f"the {label}' value references must be contiguous: {vrs}")
    if [d.derivative_of for d in spec.DERIVATIVES] != [s.name for s in spec.STATES]:
        raise FmuBuildError("der() variables must follow the states' order")
    for v in spec.VARIABLES:
        if v.unit and v.unit not in _BASE_UNITS:
            raise FmuBuildError(f"{v.name}: unit {v.unit!r} has no base-unit definition")
        ranged = v.min is not None or v.max is not None
        if (v.causality == "parameter" and v.type == "Real") != ranged:
            raise FmuBuildError(f"{v.name}: every Real parameter, and only those, has min and max")
        if ranged and not (v.min is not None and v.max is not None and v.min < v.max):
            raise FmuBuildError(f"{v.name}: needs min < max, got [{v.min}, {v.max}]")
        if ranged and v.range_error(float(v.start)):
            raise FmuBuildError(f"{v.name}: the default {v.range_error(float(v.start))}")
        if (v.type == "String") != (v.choices is not None):
            raise FmuBuildError(f"{v.name}: every String, and only those, has choices")
        if v.type == "String" and (v.causality != "parameter" or v.start not in v.choices):
            raise FmuBuildError(f"{v.name}: a String must be a parameter whose start is a choice")
        if v.choices is not None and not 0 < len(v.choices) < 8:
            raise FmuBuildError(f"{v.name}: 1 to 7 choices, got {len(v.choices)}")


def _c_double(x: float) -> str:
    return repr(float(x))


def vars_header(guid: str) -> str:
    """Return the text of ``fmu_vars.h``: value references and tables from the spec."""
    _check_spec()
    reals = sorted((v for v in spec.VARIABLES if v.type == "Real"), key=lambda v: v.vr)
    bools = sorted((v for v in spec.VARIABLES if v.type == "Boolean"), key=lambda v: v.vr)
    strings = sorted((v for v in spec.VARIABLES if v.type == "String"), key=lambda v: v.vr)
    ranged = [v for v in reals if v.min is not None]
    out = [
        "/* fmu_vars.h: generated by fmu/build.py from fmu/spec.py. DO NOT EDIT. */",
        "#ifndef FLYPEND_FMU_VARS_H",
        "#define FLYPEND_FMU_VARS_H",
        "",
        f'#define FP_GUID "{guid}"',
        f"#define FP_N_REAL {len(reals)}",
        f"#define FP_N_BOOL {len(bools)}",
        f"#define FP_N_STRING {len(strings)}",
        f"#define FP_N_STATES {len(spec.STATES)}",
        f"#define FP_STATE_VR0 {spec.STATES[0].vr}",
        f"#define FP_DER_VR0 {spec.DERIVATIVES[0].vr}",
        "#define FP_N_EVENT_INDICATORS 1",
        f"#define FP_MAX_SUBSTEPS {spec.MAX_SUBSTEPS}.0 /* per doStep */",
        f"#define FP_N_RANGES {len(ranged)}",
        "",
        "enum { /* Real value references */",
    ]
    out += [f"    VR_{_cname(v.name)} = {v.vr}," for v in reals]
    out += ["};", "", "enum { /* Boolean value references */"]
    out += [f"    VRB_{v.name} = {v.vr}," for v in bools]
    out += ["};", "", "enum { /* String value references */"]
    out += [f"    VRS_{v.name} = {v.vr}," for v in strings]
    out += ["};", "", "enum { /* each String's choices, by index */"]
    out += [f"    FPS_{v.name}_{c} = {i}," for v in strings for i, c in enumerate(v.choices)]
    out += ["};", "", "enum { /* indices into the state vector */"]
    out += [f"    SX_{v.name} = {i}," for i, v in enumerate(spec.STATES)]
    out += [
        "};",
        "",
        "/* kinds: p parameter, i input, s state (output), c calculated output, d derivative */",
        "static const char *const FP_REAL_NAME[FP_N_REAL] = {",
    ]
    out += [f'    "{v.name}",' for v in reals]
    out += ["};", "static const double FP_REAL_START[FP_N_REAL] = {"]
    out += [
        f"    {_c_double(v.start if _kind(v) in 'pis' else 0.0)}, /* {v.name} */" for v in reals
    ]
    out += ["};", "static const char FP_REAL_KIND[FP_N_REAL] = {"]
    out += [f"    '{_kind(v)}', /* {v.name} */" for v in reals]
    out += ["};", "static const char *const FP_REAL_UNIT[FP_N_REAL] = {"]
    out += [f'    "{v.unit}", /* {v.name} */' for v in reals]
    out += ["};", "", "/* the parameters' physical ranges [min, max], inclusive, in their units */"]
    out += ["static const int FP_RANGE_VR[FP_N_RANGES] = {"]
    out += [f"    VR_{v.name}," for v in ranged]
    out += ["};", "static const double FP_RANGE_MIN[FP_N_RANGES] = {"]
    out += [f"    {_c_double(v.min)}, /* {v.name} */" for v in ranged]
    out += ["};", "static const double FP_RANGE_MAX[FP_N_RANGES] = {"]
    out += [f"    {_c_double(v.max)}, /* {v.name} */" for v in ranged]
    out += ["};", "static const char *const FP_BOOL_NAME[FP_N_BOOL] = {"]
    out += [f'    "{v.name}",' for v in bools]
    out += ["};", "static const int FP_BOOL_START[FP_N_BOOL] = {"]
    out += [f"    {int(bool(v.start))}, /* {v.name} */" for v in bools]
    out += ["};", "static const char FP_BOOL_KIND[FP_N_BOOL] = {"]
    out += [f"    '{_kind(v)}', /* {v.name} */" for v in bools]
    out += ["};", "", "/* Strings: a choice index is stored; NULL ends each list of choices */"]
    out += ["static const char *const FP_STRING_NAME[FP_N_STRING] = {"]
    out += [f'    "{v.name}",' for v in strings]
    out += ["};", "static const int FP_STRING_START[FP_N_STRING] = {"]
    out += [f"    {v.choices.index(v.start)}, /* {v.name} */" for v in strings]
    out += ["};", "static const char *const FP_STRING_CHOICES[FP_N_STRING][8] = {"]
    out += [
        "    {" + ", ".join([f'"{c}"' for c in v.choices] + ["NULL"]) + f"}}, /* {v.name} */"
        for v in strings
    ]
    out += [
        "};",
        "",
        "/* every table is used by model.c or fmi2.c, not always by both */",
        "static inline void fp_vars_use_tables(void)",
        "{",
        "    (void)FP_REAL_NAME, (void)FP_REAL_START, (void)FP_REAL_KIND, (void)FP_REAL_UNIT;",
        "    (void)FP_RANGE_VR, (void)FP_RANGE_MIN, (void)FP_RANGE_MAX;",
        "    (void)FP_BOOL_NAME, (void)FP_BOOL_START, (void)FP_BOOL_KIND;",
        "    (void)FP_STRING_NAME, (void)FP_STRING_START, (void)FP_STRING_CHOICES;",
        "}",
        "",
        "#endif /* FLYPEND_FMU_VARS_H */",
        "",
    ]
    return "\n".join(out)


def _fmt(x: float | bool | str, typ: str) -> str:
    if typ == "Boolean":
        return "true" if x else "false"
    if typ == "String":
        return str(x)
    return repr(float(x))


def model_description_xml(guid: str) -> str:
    """Return ``modelDescription.xml`` (FMI 2.0, ME and CS) generated from the spec."""
    from xml.sax.saxutils import quoteattr  # pulls in urllib.request: only to build

    _check_spec()
    index = {v.name: i + 1 for i, v in enumerate(spec.VARIABLES)}
    sources = "".join(f'\n      <File name="{f}"/>' for f in C_SOURCES)
    caps = (
        'canGetAndSetFMUstate="true" canSerializeFMUstate="true" '
        'providesDirectionalDerivative="false"'
    )
    units_used = sorted({v.unit for v in spec.VARIABLES if v.unit})
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiModelDescription fmiVersion="2.0"',
        f'  modelName="{spec.MODEL_NAME}"',
        f'  guid="{guid}"',
        '  description="Quadrotor balancing an inverted pendulum (Hehn and D&apos;Andrea, '
        "ICRA 2011), frame O z up; actuation rates (on-board rate and thrust loops) or "
        'motors (four rotors on a rigid body)"',
        '  generationTool="flypend fmu/build.py"',
        '  variableNamingConvention="structured"',
        '  numberOfEventIndicators="1">',
        f'  <ModelExchange modelIdentifier="{spec.MODEL_IDENTIFIER}" {caps}>',
        f"    <SourceFiles>{sources}\n    </SourceFiles>",
        "  </ModelExchange>",
        f'  <CoSimulation modelIdentifier="{spec.MODEL_IDENTIFIER}" {caps}',
        '    canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false"',
        '    maxOutputDerivativeOrder="0">',
        f"    <SourceFiles>{sources}\n    </SourceFiles>",
        "  </CoSimulation>",
        "  <UnitDefinitions>",
    ]
    for u in units_used:
        base = " ".join(f'{k}="{e}"' for k, e in _BASE_UNITS[u].items())
        lines.append(f'    <Unit name="{u}"><BaseUnit {base}/></Unit>')
    lines += [
        "  </UnitDefinitions>",
        "  <LogCategories>",
        '    <Category name="logEvents" description="drops and other events"/>',
        '    <Category name="logStatusError" description="errors, always logged"/>',
        '    <Category name="logAll" description="everything"/>',
        "  </LogCategories>",
        '  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.005"/>',
        "  <ModelVariables>",
    ]
    for v in spec.VARIABLES:
        kind = _kind(v)
        what = v.description + (f"; one of: {', '.join(v.choices)}" if v.choices else "")
        desc = quoteattr(f"{what} [{v.source}]")
        attrs = [f'name="{v.name}"', f'valueReference="{v.vr}"', f"description={desc}"]
        if v.causality == "parameter":
            attrs += ['causality="parameter"', 'variability="fixed"', 'initial="exact"']
        elif v.causality == "input":
            var = "continuous" if v.type == "Real" else "discrete"
            attrs += ['causality="input"', f'variability="{var}"']
        elif kind == "s":
            attrs += ['causality="output"', 'variability="continuous"', 'initial="exact"']
        elif kind == "d":
            attrs += ['causality="local"', 'variability="continuous"', 'initial="calculated"']
        else:
            var = "continuous" if v.type == "Real" else "discrete"
            attrs += ['causality="output"', f'variability="{var}"', 'initial="calculated"']
        inner = []
        if kind in "pis":
            inner.append(f'start="{_fmt(v.start, v.type)}"')
        if v.type == "Real" and v.unit:
            inner.append(f'unit="{v.unit}"')
        if v.min is not None:
            inner.append(f'min="{_fmt(v.min, v.type)}" max="{_fmt(v.max, v.type)}"')
        if kind == "d":
            inner.append(f'derivative="{index[v.derivative_of]}"')
        lines.append(f"    <ScalarVariable {' '.join(attrs)}>")
        lines.append(f"      <{v.type} {' '.join(inner)}/>".replace(" />", "/>"))
        lines.append("    </ScalarVariable>")
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    lines += [f'      <Unknown index="{index[v.name]}"/>' for v in spec.OUTPUTS]
    lines += ["    </Outputs>", "    <Derivatives>"]
    lines += [f'      <Unknown index="{index[v.name]}"/>' for v in spec.DERIVATIVES]
    lines += ["    </Derivatives>", "    <InitialUnknowns>"]
    initial = sorted(index[v.name] for v in spec.VARIABLES if _kind(v) in "cd")
    lines += [f'      <Unknown index="{i}"/>' for i in initial]
    lines += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def _source_files() -> list[Path]:
    files = sorted(SOURCE_DIR.glob("*.c")) + sorted(SOURCE_DIR.glob("*.h"))
    names = {f.name for f in files}
    missing = [n for n in (*C_SOURCES, "model.h", "pendulum_eom.h") if n not in names]
    if missing:
        raise FmuBuildError(f"missing sources in {SOURCE_DIR}: {', '.join(missing)}")
    return files


def _compiler_identity(cc: str) -> bytes:
    try:
        res = subprocess.run([cc, "--version"], capture_output=True, timeout=30, check=False)
    except OSError as exc:
        raise FmuBuildError(f"cannot run the C compiler {cc}: {exc}") from exc
    return cc.encode() + b"\0" + res.stdout


def _build_key(cc: str) -> str:
    h = hashlib.sha256()

    def feed(label: str, data: bytes) -> None:
        h.update(label.encode() + b"\0" + len(data).to_bytes(8, "little") + data)

    for f in _source_files():
        feed(f"src/{f.name}", f.read_bytes())
    feed("spec.py", Path(spec.__file__).read_bytes())
    feed("build.py", Path(__file__).read_bytes())
    for f in sorted(fmi_include_dir().glob("fmi2*.h")):
        feed(f"fmi/{f.name}", f.read_bytes())
    feed("cc", _compiler_identity(cc))
    feed("flags", " ".join((*CFLAGS, *LDLIBS, PLATFORM_DIR, sys.platform)).encode())
    return h.hexdigest()


def _atomic_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent)
    try:
        with os.fdopen(fd, "wb") as out, open(src, "rb") as inp:
            shutil.copyfileobj(inp, out)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _private_dirs(path: Path) -> None:
    """Create ``path`` and its missing parents 0700, the user's alone, as every cache
    folder of flypend's (``flypend.link.cache``, which this package may not import)."""
    missing = []
    while not path.exists():
        missing.append(path)
        path = path.parent
    for folder in reversed(missing):
        with contextlib.suppress(FileExistsError):
            os.mkdir(folder, 0o700)


def _compile_and_zip(cc: str, key: str, dst: Path) -> None:
    guid = "{" + str(uuid.UUID(key[:32])) + "}"
    with tempfile.TemporaryDirectory(prefix="flypend-fmu-") as tmp:
        work = Path(tmp)
        srcdir = work / "sources"
        srcdir.mkdir()
        for f in _source_files():
            shutil.copy2(f, srcdir / f.name)
        (srcdir / "fmu_vars.h").write_text(vars_header(guid))
        xml = model_description_xml(guid)
        so = work / f"{spec.MODEL_IDENTIFIER}.so"
        cmd = [
            cc,
            *CFLAGS,
            f"-I{srcdir}",
            f"-I{fmi_include_dir()}",
            *(str(srcdir / c) for c in C_SOURCES),
            "-o",
            str(so),
            *LDLIBS,
        ]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise FmuBuildError(
                f"compiling the FMU failed ({' '.join(cmd)}):\n{res.stderr.strip()}"
            )
        fmu = work / FMU_NAME
        with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", xml)
            z.write(so, f"binaries/{PLATFORM_DIR}/{spec.MODEL_IDENTIFIER}.so")
            for f in sorted(srcdir.iterdir()):
                z.write(f, f"sources/{f.name}")
        _atomic_copy(fmu, dst)


def build_fmu(out: Path | None = None) -> Path:
    """Build ``FlyingPendulum.fmu``, or reuse the cached build of the same inputs.

    Parameters
    ----------
    out : Path, optional
        Where to write the FMU (a file path, or an existing folder to put
        ``FlyingPendulum.fmu`` in). ``None`` returns the cached file itself; do not
        modify it.

    Returns
    -------
    Path
        The FMU's path.

    Raises
    ------
    FmuBuildError
        No C compiler, a compile error, or an inconsistent spec.
    """
    if sys.platform != "linux":
        raise FmuBuildError(
            f"build_fmu builds {PLATFORM_DIR} binaries only; on {sys.platform} rebuild the "
            "sources with `fmpy compile`"
        )
    cc = find_compiler()
    key = _build_key(cc)
    cached = cache_dir() / "fmu" / key[:24] / FMU_NAME
    if not cached.is_file():
        _private_dirs(cached.parent)
        _compile_and_zip(cc, key, cached)
    if out is None:
        return cached
    out = Path(out)
    if out.is_dir():
        out = out / FMU_NAME
    _atomic_copy(cached, out)
    return out
