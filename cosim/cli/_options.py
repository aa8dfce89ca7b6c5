"""The checks of the options done before any work: output folders and files, the plant FMU, durations, value
ranges and the size of a run. Each raises :class:`~cosim.cli.CliError` naming the option."""

from __future__ import annotations

import math
import os
import re
import sys
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING
from xml.etree import ElementTree as ET

from ._errors import CliError

if TYPE_CHECKING:
    from ..scenario import Scenario

__all__ = [
    "check_duration",
    "check_fmu",
    "check_layers",
    "check_out_dir",
    "check_out_file",
    "check_run_size",
    "default_fmu",
    "fractions",
]


def fractions(values: Sequence[float], n: int, option: str, what: str) -> list[float]:
    """``n`` values in [0, 1] (``what`` says what they are, for the message)."""
    if len(values) != n:
        raise CliError(f"{option} needs {n} values ({what}), got {len(values)}")
    bad = [v for v in values if not (math.isfinite(v) and 0.0 <= v <= 1.0)]
    if bad:
        raise CliError(f"{option} values must be in [0, 1], got {', '.join(f'{v:g}' for v in values)}")
    return [float(v) for v in values]


def check_layers(n: int | None, option: str = "--layers") -> int | None:
    """A number of layers in 1..MAX_LAYERS (64; or None: not given)."""
    from fmu_plant.params import MAX_LAYERS

    if n is not None and not 1 <= n <= MAX_LAYERS:
        raise CliError(f"{option} must be an integer in 1..{MAX_LAYERS}, got {n}")
    return n


def check_duration(value: float, te: float, option: str) -> float:
    """A run duration, s: finite, at least one sample period ``te`` (s) and a whole number of them."""
    if not math.isfinite(value):
        raise CliError(f"{option} must be a finite number of seconds, got {value!r}")
    if not value >= te:
        raise CliError(f"{option} must be at least te_s = {te:g} s, got {value:g}")
    n = value / te
    if abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise CliError(f"{option} must be a whole number of samples of te_s = {te:g} s, got {value:g}")
    return float(value)


def _format_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000:
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"


def check_run_size(sc: Scenario, kinds: list[str], option: str) -> None:
    """Refuse at once a run whose results would not fit the memory bound (see the README)."""
    from ..results import MEMORY_LIMIT_BYTES, estimated_run_memory

    n_dist = len({d.parameter for d in sc.disturbances})
    n_samples = sc.duration_s / sc.te_s
    need = estimated_run_memory(n_samples, len(kinds), sc.n_layers, n_dist)
    if need <= MEMORY_LIMIT_BYTES:
        return
    per_sample = estimated_run_memory(1, len(kinds), sc.n_layers, n_dist)
    max_d = math.floor(MEMORY_LIMIT_BYTES / per_sample) * sc.te_s
    raise CliError(
        f"{option} {sc.duration_s:g} s is {n_samples:.4g} samples x {len(kinds)} controller(s): the results would "
        f"need about {_format_bytes(need)} of memory, more than the {_format_bytes(MEMORY_LIMIT_BYTES)} a run may "
        f"use; the longest allowed here is --duration {max_d:g} s"
    )


# ---------------------------------------------------------------------------------------------------
# folders and files
# ---------------------------------------------------------------------------------------------------
def check_out_dir(path: Path, option: str) -> Path:
    """``path`` is (or can be created as) a folder this process can write into; nothing is left behind."""
    if path.exists():
        if not path.is_dir():
            raise CliError(f"{option} {path} is an existing file, not a folder")
        probe = path
    else:
        probe = path.parent
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        if not probe.is_dir():
            raise CliError(f"{option} {path} cannot be created: {probe} is a file, not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".waterflood-probe-", dir=probe))
    except OSError as exc:
        where = "" if probe == path else f" (in {probe})"
        raise CliError(f"{option} {path} is not writable{where}: {exc.strerror or exc}") from None
    return path


def check_out_file(path: Path, option: str, force: bool) -> Path:
    """``path`` is a file that can be written (replaced only with ``force``) in a writable folder."""
    if path.is_dir():
        raise CliError(f"{option} {path} is a folder; give a file name")
    if path.exists() and not force:
        raise CliError(f"{option} {path} exists; add --force to replace it")
    check_out_dir(path.parent, f"the folder of {option}")
    return path


# ---------------------------------------------------------------------------------------------------
# the plant FMU
# ---------------------------------------------------------------------------------------------------
def _read_fmu_archive(path: Path, option: str) -> tuple[set[str], bytes]:
    """The file names in the FMU archive ``path`` and its modelDescription.xml."""
    if not path.exists():
        raise CliError(
            f"{option}: plant FMU {path} not found (build one with: python build_fmu.py, or run with --in-process)"
        )
    if not path.is_file():
        raise CliError(f"{option} {path} is not a file")
    try:
        if not zipfile.is_zipfile(path):
            raise CliError(f"{option} {path} is not an FMU: not a zip archive")
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            if "modelDescription.xml" not in names:
                raise CliError(f"{option} {path} is not an FMU: it has no modelDescription.xml")
            xml = z.read("modelDescription.xml")
    except (OSError, zipfile.BadZipFile) as exc:
        raise CliError(f"{option} {path} cannot be read: {exc}") from None
    return names, xml


def check_fmu(path: Path, n_layers: int, option: str) -> Path:
    """``path`` is a readable FMI 2.0 co-simulation FMU of our plant, for this platform and ``n_layers``."""
    from fmpy import platform, sharedLibraryExtension

    from fmu_plant.build import MODEL_IDENTIFIER

    names, xml = _read_fmu_archive(path, option)
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise CliError(f"{option} {path}: modelDescription.xml is not valid XML ({exc})") from None
    cs = root.find("CoSimulation")
    if root.tag != "fmiModelDescription" or root.get("fmiVersion") != "2.0" or cs is None:
        raise CliError(f"{option} {path} is not an FMI 2.0 co-simulation FMU")
    ident = cs.get("modelIdentifier")
    var_names = [v.get("name", "") for v in root.iter("ScalarVariable")]
    n_fmu = sum(1 for v in var_names if re.fullmatch(r"q\[\d+\]", v))
    if ident != MODEL_IDENTIFIER or n_fmu < 1 or "beta0" not in var_names:
        raise CliError(
            f"{option} {path} is not the plant FMU: model identifier {ident!r}, expected {MODEL_IDENTIFIER!r} "
            "with outputs q[i] and input beta0"
        )
    binary = f"binaries/{platform}/{ident}{sharedLibraryExtension}"
    if binary not in names:
        have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
        raise CliError(
            f"{option} {path} has no binary for this platform ({binary} missing; it has: {', '.join(have) or 'none'})"
        )
    if n_fmu != n_layers:
        raise CliError(
            f"{option} {path} has {n_fmu} layers but the scenario's well has {n_layers}: build a matching one with "
            f"python build_fmu.py --layers {n_layers}"
        )
    return path


def default_fmu(n_layers: int) -> Path:
    """build/LayeredInjectionWell.fmu in the current folder (checked, or built first if it is missing)."""
    from fmu_plant.build import FMU_NAME, build_fmu

    path = Path("build") / FMU_NAME
    what = f"the default plant FMU {path} (give --fmu FILE or --in-process)"
    if path.exists():
        return check_fmu(path, n_layers, what)
    check_out_dir(path.parent, f"the FMU folder {path.parent} (give --fmu FILE or --in-process)")
    print(f"building the plant FMU into {path} (first run)", file=sys.stderr, flush=True)
    return build_fmu(path.parent, n_layers=n_layers)
