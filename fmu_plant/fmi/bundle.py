"""The private package an FMU ships: its slave module and everything that module imports from the project.

An FMU of this project runs its own copy of the code, not the installed packages (which may be another version,
or absent): the build copies the slave's module and the project modules it imports, at any depth and at function
level too, into one package of the FMU's resources (:func:`private_package`). The list is derived from the
imports, so it cannot miss a module.

Where a module lands in the package: the modules of the slave's own package (``controllers``, ``fmu_plant`` or
``cosim.engines``) and of ``fmu_plant`` (the FMI boundary :mod:`fmu_plant.fmi`, which every slave imports) keep
their path below that package, so ``controllers/mpc.py`` is ``mpc.py`` and ``fmu_plant/fmi/guarded.py`` is
``fmi/guarded.py``. The package's own ``__init__.py`` is written by the builder; the ``__init__.py`` of a
subpackage (``fmi/``) ships. Relative imports therefore resolve inside the package as in the project; an
absolute import of a project module (the controller slave's ``from fmu_plant.fmi import ...``) is rewritten to
the relative import of its copy (``from .fmi import ...``), on the same line, so line numbers stay. Importing a
project module that would not ship (another package, or the ``__init__`` of the slave's package) fails the
build with the importing module and the import named, and so do two modules that would land on the same file.
"""

from __future__ import annotations

import ast
import importlib.util
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

__all__ = ["PrivatePackage", "private_package"]

#: the package whose modules land below the private package's root next to the slave's (``fmu_plant``)
_BOUNDARY_ROOT = __name__.rsplit(".", 2)[0]
_FROM = re.compile(rb"from\s+(\.*[\w.]*)\s+import\b")


@dataclass(frozen=True)
class PrivatePackage:
    """The files of an FMU's private package."""

    slave_module: str
    """Module of the package that defines the slave class (``"fmu_slave"``)."""
    files: Mapping[str, bytes]
    """File path inside the package (``"mpc.py"``, ``"fmi/guarded.py"``) -> content, the package's own
    ``__init__.py`` excepted."""


class _Layout:
    """Where the modules of the project land in the private package of one slave."""

    def __init__(self, slave_module: str) -> None:
        package = slave_module.rpartition(".")[0]
        if not package:
            raise ValueError(f"the slave module {slave_module!r} must be inside a package")
        self.slave_module = slave_module
        self.roots = tuple(sorted({package, _BOUNDARY_ROOT}, key=len, reverse=True))
        self.tops = {r.split(".")[0] for r in self.roots}
        self._dirs: dict[str, Path] = {}

    def in_project(self, module: str) -> bool:
        return module.split(".")[0] in self.tops

    def root_of(self, module: str) -> str | None:
        return next((r for r in self.roots if module == r or module.startswith(r + ".")), None)

    def target(self, module: str, importer: str) -> str:
        """The module's name inside the package ('' for the package itself)."""
        root = self.root_of(module)
        if root is None:
            raise ValueError(
                f"{importer} imports {module}, which the FMU of {self.slave_module} cannot ship "
                f"(only modules of {' and '.join(self.roots)} are copied into it)"
            )
        return module[len(root) + 1 :]

    def source(self, module: str) -> tuple[Path, bool] | None:
        """(file, is a package) of a project module below a root; None if there is no such module."""
        root = self.root_of(module)
        if root is None:
            return None
        if root not in self._dirs:
            spec = importlib.util.find_spec(root)
            if spec is None or not spec.submodule_search_locations:
                raise ValueError(f"{root} is not a package")
            self._dirs[root] = Path(next(iter(spec.submodule_search_locations)))
        base = self._dirs[root].joinpath(*module[len(root) + 1 :].split(".")) if module != root else self._dirs[root]
        if base.joinpath("__init__.py").is_file():
            return base / "__init__.py", True
        if module != root and base.with_suffix(".py").is_file():
            return base.with_suffix(".py"), False
        return None


def _absolute(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The module an ``from ... import`` in ``module`` imports from."""
    if not node.level:
        return node.module or ""
    parts = module.split(".") if is_package else module.split(".")[:-1]
    parts = parts[: len(parts) - (node.level - 1)]
    return ".".join(parts + ([node.module] if node.module else []))


def _relative(importer: str, is_package: bool, target: str) -> tuple[int, str]:
    """(level, module) of the relative import of ``target`` from ``importer`` (names inside the package)."""
    here = [p for p in (importer if is_package else importer.rpartition(".")[0]).split(".") if p]
    there = [p for p in target.split(".") if p]
    common = 0
    while common < min(len(here), len(there)) and here[common] == there[common]:
        common += 1
    return len(here) - common + 1, ".".join(there[common:])


def private_package(slave_module: str) -> PrivatePackage:
    """The private package of the FMU whose slave class is defined in ``slave_module`` (``"controllers.fmu_slave"``).

    Raises
    ------
    ValueError
        A module imports a project module that cannot ship (named with the import), a project module is imported
        with ``import x.y`` (use ``from x import y``), or two modules would land on the same file.

    Parameters
    ----------
    slave_module : str
        The module that defines the slave class.
    """
    layout = _Layout(slave_module)
    files: dict[str, bytes] = {}
    origin: dict[str, str] = {}  # file in the package -> the project module it is a copy of
    todo, done = [slave_module], set()
    while todo:
        module = todo.pop()
        if module in done:
            continue
        done.add(module)
        found = layout.source(module)
        if found is None:
            raise ValueError(f"{module} (imported by the FMU of {slave_module}) is not a module of the project")
        path, is_package = found
        name = layout.target(module, module)
        file = "/".join(name.split(".")) + ("/__init__.py" if is_package else ".py")
        if file in origin and origin[file] != module:
            raise ValueError(f"{module} and {origin[file]} would both be {file} in the FMU of {slave_module}")
        origin[file] = module
        data = path.read_bytes()
        lines = data.splitlines(keepends=True)
        rewrites: list[tuple[int, int, str]] = []  # (line, column, the module as the import must name it)
        for node in ast.walk(ast.parse(data, filename=str(path))):
            if isinstance(node, ast.Import):
                bad = [a.name for a in node.names if layout.in_project(a.name)]
                if bad:
                    raise ValueError(
                        f"{module}, line {node.lineno}: 'import {bad[0]}' cannot ship; use 'from ... import'"
                    )
                continue
            if not isinstance(node, ast.ImportFrom):
                continue
            base = _absolute(module, is_package, node)
            if not layout.in_project(base):
                continue
            deps = [f"{base}.{a.name}" for a in node.names if layout.source(f"{base}.{a.name}") is not None]
            root = layout.root_of(base)
            if base != root:
                deps.append(base)
            elif len(deps) < len(node.names):  # names of a root package's __init__, which does not ship
                raise ValueError(
                    f"{module}, line {node.lineno}: imports names of {base} itself; the FMU of {slave_module} "
                    "ships its modules, not its __init__"
                )
            for dep in deps:
                dep_root = layout.root_of(dep) or ""
                parts = dep.split(".")
                todo += [".".join(parts[:k]) for k in range(len(dep_root.split(".")) + 1, len(parts) + 1)]
            level, rel = _relative(name, is_package, layout.target(base, module))
            if (node.level, node.module or "") != (level, rel):
                rewrites.append((node.lineno, node.col_offset, "." * level + rel))
        for lineno, col, new in sorted(rewrites, reverse=True):  # right to left: the offsets stay valid
            line = lines[lineno - 1]
            m = _FROM.match(line, col)
            if m is None:
                raise ValueError(f"{module}, line {lineno}: cannot rewrite this import for the FMU")
            lines[lineno - 1] = line[: m.start(1)] + new.encode("ascii") + line[m.end(1) :]
        files[file] = b"".join(lines)
    module_name = layout.target(slave_module, slave_module)
    return PrivatePackage(slave_module=module_name, files=dict(sorted(files.items())))
