"""Build the native (Python-free) plant FMUs: FMI 2.0 and FMI 3.0 co-simulation from one C core.

:func:`build_native_fmu` generates ``plant_model.h``/``.c`` and the modelDescription.xml from the variable table
(:mod:`fmu_plant.native.generate`), compiles the C core with the FMI 2.0 or FMI 3.0 wrapper for each platform,
and zips binaries, sources and the model description into one FMU:

* ``linux64`` (FMI 3.0: ``x86_64-linux``) with the system C compiler (``cc``, or ``$CC``), ``-std=c99 -Wall
  -Wextra -Werror``;
* ``win64`` (``x86_64-windows``) and ``darwin64`` (``x86_64-darwin`` and ``aarch64-darwin``) cross-compiled with
  the ``ziglang`` package (``python -m ziglang cc -target ...``). FMI 2.0 has one ``darwin64`` folder: it holds
  a universal Mach-O binary with both architectures (:func:`fat_macho`), as the Reference FMUs do.

The C sources ship in every FMU (``sources/``), declared in modelDescription.xml (FMI 2.0 ``SourceFiles``) and in
``sources/buildDescription.xml`` (FMI 3.0), so a tool on any platform can compile it. The FMU is written to a
temporary name and renamed: the destination is either complete or untouched.
"""

from __future__ import annotations

import importlib.resources
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path

from ..params import WellParams
from ..variables import MICRO_STEP
from .generate import (
    MODEL_IDENTIFIER,
    build_description,
    generate,
    model_description_fmi2,
    model_description_fmi3,
)

__all__ = [
    "FMI_VERSIONS",
    "PLATFORMS",
    "NativeBuildError",
    "build_native_fmu",
    "build_native_fmus",
    "compile_binaries",
    "compile_library",
    "fat_macho",
    "native_fmu_name",
    "source_dir",
    "write_fmu_archive",
]

FMI_VERSIONS = ("2", "3")
#: platform name (as ``--platforms`` takes it) -> per FMI version the binaries folder and the compiler targets
PLATFORMS: dict[str, dict[str, tuple[str, tuple[str, ...]]]] = {
    "linux64": {"2": ("linux64", ("host",)), "3": ("x86_64-linux", ("host",))},
    "win64": {"2": ("win64", ("x86_64-windows-gnu",)), "3": ("x86_64-windows", ("x86_64-windows-gnu",))},
    "darwin64": {
        "2": ("darwin64", ("x86_64-macos", "aarch64-macos")),
        "3": ("x86_64-darwin", ("x86_64-macos",)),
    },
}
#: FMI 3.0 has a folder per architecture: darwin64 gives two
_EXTRA_FMI3 = {"darwin64": (("aarch64-darwin", ("aarch64-macos",)),)}
_EXT = {"linux": ".so", "windows": ".dll", "macos": ".dylib", "host": ".so"}
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-fvisibility=hidden")
_CORE_FILES = ("plant_core.h", "plant_core.c")
_HEADERS = {
    "2": ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
    "3": ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
}


class NativeBuildError(RuntimeError):
    """The native FMU could not be built (the message names the step and the compiler's output)."""


def source_dir() -> Path:
    """The C sources shipped with the package (``fmu_plant/native/src``)."""
    return Path(str(importlib.resources.files(__package__ or "fmu_plant.native") / "src"))


def native_fmu_name(fmi: str) -> str:
    """File name of the native plant FMU of FMI version ``fmi`` ("2" or "3").

    Parameters
    ----------
    fmi : str
        FMI version, "2" or "3".

    Returns
    -------
    str
        ``<ModelIdentifier>-native-fmi<fmi>.fmu``.
    """
    return f"{MODEL_IDENTIFIER}-native-fmi{fmi}.fmu"


def _compiler(target: str, sanitize: bool) -> list[str]:
    if target == "host":
        cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
        if not cc:
            raise NativeBuildError("no C compiler found for linux64 (install cc or gcc, or set CC)")
        flags = [cc, *CFLAGS, "-fPIC"]
        if sanitize:
            flags += ["-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-fno-sanitize-recover=undefined"]
        return flags
    import importlib.util

    if importlib.util.find_spec("ziglang") is None:
        raise NativeBuildError(f"cross-compiling for {target} needs the ziglang package (pip install ziglang)")
    return [sys.executable, "-m", "ziglang", "cc", "-target", target, *CFLAGS]


def compile_library(sources: Path, files: Sequence[str], target: str, out: Path, sanitize: bool = False) -> Path:
    """Compile ``files`` (in ``sources``) into the shared library ``out`` for ``target`` ("host" or a zig target).

    Parameters
    ----------
    sources : Path
        Folder holding the C files and headers (the compiler runs there).
    files : Sequence of str
        Names of the C files in ``sources`` to compile.
    target : str
        "host" (the system compiler, ``$CC``, ``cc`` or ``gcc``) or a zig target triple such as
        "x86_64-windows-gnu" (cross-compiled with ``python -m ziglang cc``).
    out : Path
        The shared library to write.
    sanitize : bool, optional
        Host only: compile with ``-fsanitize=address,undefined``.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    NativeBuildError
        No compiler for ``target``, or the compilation failed (the message holds the command and its output).
    """
    cmd = [*_compiler(target, sanitize), "-shared", "-o", str(out), *[str(sources / f) for f in files]]
    if not target.startswith("x86_64-windows"):
        cmd.append("-lm")
    env = dict(os.environ)
    if target != "host":  # zig keeps its cache in the user's cache folder unless told otherwise
        env.setdefault("ZIG_GLOBAL_CACHE_DIR", str(Path(tempfile.gettempdir()) / "waterflood-zig-cache"))
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(sources))
    if proc.returncode != 0 or not out.is_file():
        raise NativeBuildError(f"compiling the plant for {target} failed:\n{' '.join(cmd)}\n{proc.stdout}{proc.stderr}")
    return out


def write_fmu_archive(out_path: Path, model_description: str | bytes, binaries: dict[str, Path], sources: Path) -> None:
    """Write the FMU ``out_path`` whole or not at all: ``modelDescription.xml``, the ``binaries`` (archive name ->
    file) and every file of the folder ``sources`` under ``sources/``, zipped to a temporary name beside it and
    renamed into place.

    Parameters
    ----------
    out_path : Path
        The FMU file to write (its folder must exist).
    model_description : str or bytes
        Content of ``modelDescription.xml``.
    binaries : dict
        Archive name (``binaries/<platform>/<ModelIdentifier>.<ext>``) -> the compiled library to store there.
    sources : Path
        Folder whose files are stored under ``sources/``.
    """
    tmp_fmu = out_path.parent / f".{out_path.name}.tmp"
    try:
        with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", model_description)
            for arc, path in binaries.items():
                z.write(path, arc)
            for f in sorted(sources.iterdir()):
                z.write(f, f"sources/{f.name}")
        os.replace(tmp_fmu, out_path)
    finally:
        if tmp_fmu.exists():
            tmp_fmu.unlink()


def compile_binaries(
    stage: Path,
    sources: Sequence[str],
    platforms: Sequence[str],
    fmi: str,
    ident: str,
    tmp: Path,
    sanitize: bool = False,
) -> dict[str, Path]:
    """Compile ``sources`` for every platform of ``platforms`` (each once) into the binaries of one FMU.

    Parameters
    ----------
    stage : path
        The folder holding the sources and headers.
    sources : sequence of str
        The C files to compile, names in ``stage``.
    platforms : sequence of str
        Keys of :data:`PLATFORMS`.
    fmi : str
        "2" or "3" (FMI 3.0 adds the Apple silicon folder of a darwin64 build).
    ident : str
        The model identifier: the binary's file name without its extension.
    tmp : path
        A scratch folder for the compiled libraries.
    sanitize : bool
        Build the host's library with AddressSanitizer and UBSan.

    Returns
    -------
    dict
        ``binaries/<folder>/<ident><ext>`` -> the compiled library (a universal Mach-O file for several targets),
        as :func:`write_fmu_archive` takes them.
    """
    binaries: dict[str, Path] = {}
    for plat in dict.fromkeys(platforms):
        jobs = [PLATFORMS[plat][fmi], *(_EXTRA_FMI3.get(plat, ()) if fmi == "3" else ())]
        for folder, targets in jobs:
            ext = _EXT[targets[0].split("-")[1] if "-" in targets[0] else targets[0]]
            parts = []
            for k, target in enumerate(targets):
                lib = Path(tmp) / f"{folder}-{k}{ext}"
                compile_library(stage, sources, target, lib, sanitize=sanitize and target == "host")
                parts.append(lib)
            if len(parts) > 1:
                parts = [fat_macho(parts, Path(tmp) / f"{folder}-fat{ext}")]
            binaries[f"binaries/{folder}/{ident}{ext}"] = parts[0]
    return binaries


def fat_macho(thin: Sequence[Path], out: Path) -> Path:
    """A universal Mach-O file holding the thin binaries ``thin`` (each aligned at 2**14 bytes).

    Parameters
    ----------
    thin : Sequence of Path
        64-bit little-endian Mach-O libraries, one per architecture (x86_64, arm64).
    out : Path
        The universal file to write.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    NativeBuildError
        A part that is not a 64-bit little-endian Mach-O file.
    """
    align = 14
    blobs = [p.read_bytes() for p in thin]
    archs = []
    offset = 4096
    for blob in blobs:
        magic, cputype, cpusubtype = struct.unpack_from("<III", blob)
        if magic != 0xFEEDFACF:
            raise NativeBuildError(f"{out.name}: a part is not a 64-bit little-endian Mach-O file")
        offset = (offset + (1 << align) - 1) & ~((1 << align) - 1)
        archs.append((cputype, cpusubtype, offset, len(blob), align))
        offset += len(blob)
    data = bytearray(struct.pack(">II", 0xCAFEBABE, len(blobs)))
    for a in archs:
        data += struct.pack(">iiIII", *a)
    for (_, _, off, _, _), blob in zip(archs, blobs, strict=True):
        data += b"\0" * (off - len(data))
        data += blob
    out.write_bytes(bytes(data))
    return out


def _stage_sources(stage: Path, fmi: str, model_h: str, model_c: str) -> list[str]:
    src = source_dir()
    stage.mkdir(parents=True, exist_ok=True)
    for name in (*_CORE_FILES, f"fmi{fmi}_wrapper.c"):
        shutil.copyfile(src / name, stage / name)
    for name in _HEADERS[fmi]:
        shutil.copyfile(src / "include" / name, stage / name)
    (stage / "plant_model.h").write_text(model_h, encoding="utf-8")
    (stage / "plant_model.c").write_text(model_c, encoding="utf-8")
    return ["plant_model.c", "plant_core.c", f"fmi{fmi}_wrapper.c"]


def build_native_fmu(
    out_dir: str | os.PathLike,
    params: WellParams,
    fmi: str = "2",
    platforms: Sequence[str] = ("linux64",),
    micro_step_s: float = 0.1,
    sanitize: bool = False,
    name: str | None = None,
) -> Path:
    """Build one native plant FMU (FMI version ``fmi``, "2" or "3") for ``platforms`` and return its path.

    ``params`` is the well the FMU starts as (every value stays an FMU parameter, as in the pythonfmu plant);
    ``sanitize`` builds the linux64 binary with ``-fsanitize=address,undefined`` (for the tests: such a library
    needs the sanitizer runtime preloaded into the host).

    Parameters
    ----------
    out_dir : str or os.PathLike
        Destination folder (created if needed).
    params : WellParams
        The well: start values of the FMU's parameters.
    fmi : str, optional
        FMI version, "2" or "3".
    platforms : Sequence of str, optional
        Any of "linux64" (system compiler), "win64" and "darwin64" (cross-compiled with ziglang).
    micro_step_s : float, optional
        Internal integration step of the plant, s (in the range of ``fmu_plant.variables.MICRO_STEP``).
    sanitize : bool, optional
        Build the linux64 binary with the address and undefined-behaviour sanitizers.
    name : str, optional
        File name of the FMU; default :func:`native_fmu_name`.

    Returns
    -------
    Path
        The FMU written (whole, or not at all).

    Raises
    ------
    ValueError
        An unknown ``fmi`` or platform, or ``micro_step_s`` out of range.
    NativeBuildError
        A compilation failed.
    """
    if fmi not in FMI_VERSIONS:
        raise ValueError(f"fmi must be one of {FMI_VERSIONS}, got {fmi!r}")
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown or not platforms:
        raise ValueError(f"platforms must be among {sorted(PLATFORMS)}, got {list(platforms)}")
    msg = MICRO_STEP.violation("micro_step_s", float(micro_step_s))
    if msg:
        raise ValueError(msg)
    g = generate(params, float(micro_step_s))
    out_path = Path(out_dir) / (name or native_fmu_name(fmi))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="wf_native_") as tmp:
        stage = Path(tmp) / "sources"
        sources = _stage_sources(stage, fmi, g.model_h, g.model_c)
        binaries = compile_binaries(stage, sources, platforms, fmi, MODEL_IDENTIFIER, Path(tmp), sanitize)
        if fmi == "2":
            md = model_description_fmi2(g, sources)
        else:
            md = model_description_fmi3(g)
            (stage / "buildDescription.xml").write_bytes(build_description(sources))
        for junk in stage.glob("*.o"):
            junk.unlink()
        write_fmu_archive(out_path, md, binaries, stage)
    return out_path


def build_native_fmus(
    out_dir: str | os.PathLike,
    params: WellParams,
    fmi: str = "both",
    platforms: Sequence[str] = ("linux64",),
    micro_step_s: float = 0.1,
) -> list[Path]:
    """The native FMUs of ``fmi`` ("2", "3" or "both") for ``platforms``: their paths.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Destination folder (created if needed).
    params : WellParams
        The well: start values of the FMUs' parameters.
    fmi : str, optional
        "2", "3" or "both".
    platforms : Sequence of str, optional
        Any of "linux64", "win64" and "darwin64".
    micro_step_s : float, optional
        Internal integration step of the plant, s.

    Returns
    -------
    list of Path
        One FMU per FMI version, built by :func:`build_native_fmu`.
    """
    versions = FMI_VERSIONS if fmi == "both" else (fmi,)
    return [build_native_fmu(out_dir, params, v, platforms, micro_step_s) for v in versions]
