"""The cross-compiled native FMUs: a Windows DLL and Mach-O libraries (x86_64 and arm64) that export every FMI
function the FMU declares, read from their export table and symbol table (tests/binary_exports.py).

FMI 2.0: the common and the co-simulation functions of fmi2Functions.h (a co-simulation FMU need not export the
Model Exchange ones); ``darwin64`` is one universal binary with both architectures. FMI 3.0: every function of
fmi3Functions.h, in ``x86_64-windows``, ``x86_64-darwin`` and ``aarch64-darwin``. The binaries are built with
``python -m ziglang cc`` (the first build on a machine compiles zig's MinGW C runtime, about 90 s; it is cached).
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import pytest
from binary_exports import macho_exports, pe_exports

from fmu_plant.native.build import source_dir

pytestmark = [pytest.mark.fmu, pytest.mark.slow, pytest.mark.cross]

_X86_64, _ARM64 = 0x01000007, 0x0100000C  # Mach-O CPU types
_AMD64 = 0x8664  # PE machine
_LINKER = {"__dso_handle", "_mh_dylib_header"}  # defined by the Mach-O linker in every dynamic library


def _declared(version: str) -> set[str]:
    text = (source_dir() / "include" / f"fmi{version}Functions.h").read_text()
    names = re.findall(rf"FMI{version}_Export\s+fmi{version}\w+TYPE\s+(fmi{version}\w+);", text)
    if version == "3":
        return set(names)
    decl = text[text.rindex("Common Functions") :]  # the declarations (the macros come first)
    me, cs = decl.index("Functions for FMI2 for Model Exchange"), decl.index("Functions for FMI2 for Co-Simulation")
    return {n for n in names if n in decl[:me] or n in decl[cs:]}


@pytest.fixture(scope="module")
def cross_fmus(shared_build) -> dict[str, Path]:
    def make(folder: Path) -> dict[str, Path]:
        from fmu_plant.native import build_native_fmu
        from fmu_plant.params import load_well

        return {v: build_native_fmu(folder, load_well(), v, ("win64", "darwin64")) for v in ("2", "3")}

    return shared_build("native-fmus-cross", make)


def _binary(fmu: Path, folder: str, ext: str) -> bytes:
    with zipfile.ZipFile(fmu) as z:
        return z.read(f"binaries/{folder}/LayeredInjectionWell{ext}")


def test_declared_function_lists_are_complete():
    assert len(_declared("2")) == 34 and "fmi2DoStep" in _declared("2") and "fmi2SetTime" not in _declared("2")
    assert len(_declared("3")) == 75 and "fmi3InstantiateCoSimulation" in _declared("3")


def test_win64_dll_exports_every_fmi_function(cross_fmus):
    for version, folder in (("2", "win64"), ("3", "x86_64-windows")):
        info = pe_exports(_binary(cross_fmus[version], folder, ".dll"))
        assert info["machine"] == _AMD64
        missing = _declared(version) - set(info["names"])
        assert not missing, (version, sorted(missing))
        extra = {n for n in info["names"] if not n.startswith(f"fmi{version}")}
        assert not extra, (version, sorted(extra))  # only the FMI functions are visible


def test_darwin_libraries_export_every_fmi_function(cross_fmus):
    fat = macho_exports(_binary(cross_fmus["2"], "darwin64", ".dylib"))
    assert set(fat) == {_X86_64, _ARM64}
    for cpu, names in fat.items():
        missing = _declared("2") - set(names)
        assert not missing, (cpu, sorted(missing))
        assert {n for n in names if not n.startswith("fmi2")} <= _LINKER, cpu
    for folder, cpu in (("x86_64-darwin", _X86_64), ("aarch64-darwin", _ARM64)):
        thin = macho_exports(_binary(cross_fmus["3"], folder, ".dylib"))
        assert set(thin) == {cpu}
        missing = _declared("3") - set(thin[cpu])
        assert not missing, (folder, sorted(missing))
        assert {n for n in thin[cpu] if not n.startswith("fmi3")} <= _LINKER, folder


def test_readers_refuse_other_files():
    with pytest.raises(ValueError, match="not a PE file"):
        pe_exports(b"\x7fELF" + b"\0" * 100)
    with pytest.raises(ValueError, match="Mach-O"):
        macho_exports(b"\x7fELF" + b"\0" * 100)
