"""Scenario files: reading a TOML file, the files shipped in the package, a scenario by path or by name."""

from __future__ import annotations

import importlib.resources
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..exceptions import CosimError, ScenarioError
from ._parse import scenario_from_dict
from ._scenario import Scenario

__all__ = [
    "MAX_TOML_BYTES",
    "find_scenario",
    "find_shipped",
    "load_scenario",
    "read_toml",
    "shipped_files",
    "shipped_scenarios",
]

#: The largest scenario (or sweep, calibration) file read, bytes: the shipped ones are a few kB; a larger file
#: (``/dev/zero``, a wrong file) is refused before it is read whole.
MAX_TOML_BYTES = 1 << 20


def read_toml(path: Path, error: type[CosimError] = ScenarioError, what: str = "scenario file") -> dict[str, Any]:
    """The TOML document at ``path``, at most :data:`MAX_TOML_BYTES` long.

    Parameters
    ----------
    path : Path
        The file.
    error : type
        The exception raised for an unreadable file, one that is not UTF-8 or not TOML (a
        :class:`cosim.exceptions.CosimError`).
    what : str
        What the file is, for the message ("scenario file", "sweep file").
    """
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_TOML_BYTES + 1)
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror}") from None
    if len(raw) > MAX_TOML_BYTES:
        raise error(
            f"{path}: a {what} may hold at most {MAX_TOML_BYTES} bytes (MAX_TOML_BYTES, 1 MiB); this one is larger"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def shipped_files(folder: str) -> dict[str, Path]:
    """The TOML files shipped in the package folder ``cosim/<folder>``: ``{name: path}``, sorted by name.

    Parameters
    ----------
    folder : str
        "scenarios" or "sweeps".
    """
    d = Path(str(importlib.resources.files("cosim") / folder))
    return {p.stem: p for p in sorted(d.glob("*.toml"))} if d.is_dir() else {}


def find_shipped(name_or_path: str | os.PathLike, shipped: Mapping[str, Path]) -> Path | None:
    """``name_or_path`` if it exists (a folder or unreadable file is reported when it is read), else the shipped
    file of that bare name, else None.

    Parameters
    ----------
    name_or_path : str or path
        A path, or the bare name of a shipped file (no folder, no suffix).
    shipped : mapping of str to Path
        The shipped files by name (:func:`shipped_files`).
    """
    path = Path(name_or_path)
    if path.exists():
        return path
    if path.suffix == "" and path.name == str(name_or_path) and path.name in shipped:
        return shipped[path.name]
    return None


def shipped_scenarios() -> dict[str, Path]:
    """The scenarios shipped with the package: ``{name: path}``, sorted by name."""
    return shipped_files("scenarios")


def find_scenario(name_or_path: str | os.PathLike) -> Path:
    """The file of a scenario given by path or by the name of a shipped scenario (a path that exists wins).

    Parameters
    ----------
    name_or_path : str or path
        A scenario file, or the name of a shipped scenario (``waterflood scenarios`` lists them).

    Raises
    ------
    ScenarioError
        Neither an existing file nor a shipped scenario's name (the message lists the shipped names).
    """
    shipped = shipped_scenarios()
    found = find_shipped(name_or_path, shipped)
    if found is not None:
        return found
    raise ScenarioError(
        f"cannot read scenario file {Path(name_or_path)}: No such file or directory, and {str(name_or_path)!r} is "
        f"not a shipped scenario (shipped: {', '.join(shipped) or 'none'}; `waterflood scenarios` lists them)"
    )


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario TOML file, given by path or by the name of a shipped scenario.

    Parameters
    ----------
    path : str or path
        A scenario file, or the name of a shipped scenario ("paper_flow_control", ...); the format is
        documented in :mod:`cosim.scenario`.

    Raises
    ------
    ScenarioError
        Missing file, invalid TOML, unknown keys (listed) or invalid values (field, expected, got).
    """
    path = find_scenario(path)
    return scenario_from_dict(read_toml(path), source=str(path), base_dir=path.parent)
