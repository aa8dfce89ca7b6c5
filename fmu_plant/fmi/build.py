"""How this project's Python FMUs are built with pythonfmu (the plant, the controllers, the set-point source).

Every FMU ships its Python code as a *private package* in its resources folder (the slave's module and every
project module it imports, :mod:`fmu_plant.fmi.bundle`), together with its settings files, and a one-line slave
module that imports the slave class from the package. pythonfmu runs every Python
FMU of a process in one interpreter and puts each FMU's resources folder on ``sys.path``, so modules of the same
name are shared between FMUs (pythonfmu issue #228): the first FMU's ``slave`` module or ``_waterflood_plant``
package would serve every later one. Both names are therefore unique to the FMU's content:
:func:`unique_names` derives them from a SHA-256 of the model identifier, every shipped file and every resource
(``_wf_<tag>_<hash>`` and ``wf_<tag>_<hash>``), so FMUs built from other code or settings never share a module,
and two FMUs with the same names are identical. Each slave reads its settings from its *own* resources folder
(pythonfmu passes it to the instance). pythonfmu's own package (``resources/pythonfmu``) is shared, which is
harmless for FMUs built with the same pythonfmu.

:func:`build_python_fmu` stages the package and the slave module, lets pythonfmu write the archive, and hands
``modelDescription.xml`` to the caller's completion function (units, ranges, ModelStructure, ...:
:func:`fmu_plant.fmi.model_description.complete_model_description`). The FMU is written to a temporary name and
renamed, so the destination is either complete or untouched. :func:`fmu_module_names` reads the unique names back
from a built FMU.
"""

from __future__ import annotations

import hashlib
import importlib.util
import marshal
import os
import sys
import tempfile
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path

from .bundle import private_package

__all__ = ["build_python_fmu", "fmu_module_names", "unique_names"]

_HASH_CHARS = 12

#: The pythonfmu slave module of every FMU. pythonfmu 0.7 (PySlaveInstance.cpp, ``findClass``) executes the
#: slave module's file again, with the module's globals, for every new instance, and then releases one reference
#: to those globals that it never took (``Py_DECREF`` of the borrowed ``PyModule_GetDict``): a module whose
#: globals are referenced by nothing else is freed at the second fmi2Instantiate and the host crashes. Each
#: execution therefore keeps one more reference (a function, whose ``__globals__`` they are, in a list the
#: globals hold), which the release balances.
_SHIM = """\
\"\"\"pythonfmu slave module of this FMU: the slave class of its private package.\"\"\"

globals().setdefault("_FIND_CLASS_REFERENCES", []).append(lambda: None)  # pythonfmu findClass, see the FMU builder

from {package}.{module} import {cls}  # noqa: E402, F401
"""


def _bytecode_entry(name: str, source: bytes) -> tuple[str, bytes] | None:
    """``(archive name, bytes)`` of the compiled bytecode of a Python file in the FMU's resources, or None.

    An FMU is unpacked into a fresh folder for every instance, where no bytecode cache exists yet: without one,
    every module of the private package is compiled again in every run (about 80 ms for the plant). The build
    therefore ships the ``__pycache__`` files of this interpreter, as *checked hash-based* ``.pyc`` files (PEP
    552): they hold a hash of their source instead of its time stamp (which unpacking does not keep), and the
    importer uses one only if its source still has that hash (otherwise it compiles the source, as without the
    file). Another Python version looks for another file name and compiles the source.
    """
    if not (name.startswith("resources/") and name.endswith(".py")) or sys.implementation.cache_tag is None:
        return None
    try:
        code = compile(source, name, "exec", dont_inherit=True, optimize=0)  # the file of a host without -O
    except (SyntaxError, ValueError):  # not ours to refuse here: the FMU raises it when the module is imported
        return None
    flags = 0b11  # hash-based, checked against the source (PEP 552)
    header = importlib.util.MAGIC_NUMBER + flags.to_bytes(4, "little") + importlib.util.source_hash(source)
    folder, _, file = name.rpartition("/")
    return f"{folder}/__pycache__/{file[:-3]}.{sys.implementation.cache_tag}.pyc", header + marshal.dumps(code)


def unique_names(tag: str, class_name: str, files: Mapping[str, bytes]) -> tuple[str, str]:
    """``(package, slave_module)`` names unique to an FMU's content: ``_wf_<tag>_<hash>``, ``wf_<tag>_<hash>``.

    ``files`` maps every shipped file's name (package modules and resources) to its bytes.

    Parameters
    ----------
    tag : str
        Short name of the FMU type (``"plant"``, ``"pid"``, ...).
    class_name : str
        Its slave class.
    files : mapping of str to bytes
        Every shipped file by name.
    """
    if not tag.isidentifier() or not class_name.isidentifier():
        raise ValueError(f"tag and class name must be identifiers, got {tag!r}, {class_name!r}")
    h = hashlib.sha256(class_name.encode("utf-8"))
    for name in sorted(files):
        h.update(b"\0" + name.encode("utf-8") + b"\0")
        h.update(hashlib.sha256(files[name]).digest())
    digest = h.hexdigest()[:_HASH_CHARS]
    return f"_wf_{tag}_{digest}", f"wf_{tag}_{digest}"


def fmu_module_names(fmu: str | os.PathLike) -> tuple[str, str]:
    """``(slave_module, package)`` of a built FMU of this project (from ``resources/slavemodule.txt``).

    Parameters
    ----------
    fmu : str or path
        A built FMU of this project.
    """
    with zipfile.ZipFile(fmu) as z:
        slave = z.read("resources/slavemodule.txt").decode("utf-8").strip()
    if not slave.startswith("wf_"):
        raise ValueError(f"{fmu}: slave module {slave!r} is not one of this project's")
    return slave, "_" + slave


def build_python_fmu(
    *,
    out_path: str | os.PathLike,
    tag: str,
    slave: type,
    resources: Mapping[str, bytes],
    complete: Callable[[bytes], bytes],
    package_doc: str,
) -> Path:
    """Build one FMU and return its path.

    Parameters
    ----------
    out_path : path
        The ``.fmu`` file to write (its folder is created if needed).
    tag : str
        Short name in the unique module names ("plant", "pid", ...).
    slave : type
        The slave class (a :class:`fmu_plant.fmi.guarded.GuardedSlave`); its name is the FMI model identifier;
        its module and what that imports from the project ship in the FMU (:func:`~fmu_plant.fmi.private_package`).
    resources : mapping
        File name in the resources folder -> content (settings files).
    complete : callable
        ``modelDescription.xml`` bytes as pythonfmu writes them -> the completed bytes.
    package_doc : str
        Docstring of the private package's ``__init__.py``.
    """
    from pythonfmu.builder import FmuBuilder

    out_path = Path(out_path)
    class_name = slave.__name__
    package_files = private_package(slave.__module__)
    init = f'"""{package_doc}"""\n'.encode()
    shipped = {f"pkg/{name}": data for name, data in package_files.files.items()}
    shipped["pkg/__init__.py"] = init
    shipped.update({f"res/{name}": data for name, data in resources.items()})
    package, slave_module = unique_names(tag, class_name, shipped)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="wf_fmu_") as tmp:
        stage = Path(tmp) / "stage"
        pkg = stage / package
        pkg.mkdir(parents=True)
        for name, data in shipped.items():
            if name.startswith("pkg/"):
                (pkg / name[4:]).parent.mkdir(parents=True, exist_ok=True)
                (pkg / name[4:]).write_bytes(data)
        resource_paths = []
        for name, data in resources.items():
            (stage / name).write_bytes(data)
            resource_paths.append(stage / name)
        script = stage / f"{slave_module}.py"
        script.write_text(_SHIM.format(package=package, module=package_files.slave_module, cls=class_name))
        raw_dir = Path(tmp) / "raw"
        saved_path = list(sys.path)
        saved_modules = set(sys.modules)
        try:
            raw = FmuBuilder.build_FMU(
                script,
                dest=raw_dir,
                project_files=[pkg, *resource_paths],
                canGetAndSetFMUstate=True,
                canSerializeFMUstate=True,
            )
        finally:  # pythonfmu leaves its import path and the staged modules behind: remove them
            sys.path[:] = saved_path
            for name in set(sys.modules) - saved_modules:
                if name == slave_module or name == package or name.startswith(package + "."):
                    del sys.modules[name]
        tmp_fmu = out_path.parent / f".{out_path.name}.tmp"
        try:
            with zipfile.ZipFile(raw) as zin, zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as zout:
                names = set(zin.namelist())
                for item in zin.infolist():
                    data = zin.read(item.filename)
                    if item.filename == "modelDescription.xml":
                        data = complete(data)
                    zout.writestr(item, data)
                    pyc = _bytecode_entry(item.filename, data)
                    if pyc is not None and pyc[0] not in names:
                        zout.writestr(pyc[0], pyc[1])
            os.replace(tmp_fmu, out_path)
        finally:
            if tmp_fmu.exists():
                tmp_fmu.unlink()
    return out_path
