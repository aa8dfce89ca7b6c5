"""The docstring check (after python-control's ``control/tests/docstrings_test.py``): every public function and
class has a docstring, and its "Parameters" section (numpy style) names every parameter of its signature.

Public: a name in the ``__all__`` of a public module of ``fmu_plant``, ``controllers`` or ``cosim`` (a module
whose dotted name has no part starting with ``_``; a package's ``__all__`` re-exports names of its private
modules). Each object is checked once, under the module that defines it.

* A function: every parameter of its signature (``self``/``cls`` aside; ``*args`` and ``**kwargs`` by their
  names) in its "Parameters" or "Other Parameters" section.
* A class: its constructor's parameters in the class's or ``__init__``'s "Parameters" section (an inherited
  constructor's: in those of the class that defines it); a dataclass's
  field may instead have its own docstring (the string right below the field, the project's convention for
  settings) or an entry in an "Attributes" section. A class whose constructor is a builtin's (an exception, a
  protocol) has nothing to document but its docstring. A parameter whose name starts with ``_`` is private
  (a dataclass's cache field) and needs no entry.

:data:`ALLOWED` lists the few objects a rule cannot apply to, each with its reason. :data:`PENDING` (the file
``docstrings_pending.txt`` beside this one) lists the objects written before this check whose docstrings describe
their parameters in prose, not yet in a "Parameters" section; the check fails when an object not listed breaks
a rule and when a listed one no longer does (take it off the list), so the list only shrinks.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import itertools
import pkgutil
import re
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fmu_plant", "controllers", "cosim")
SECTIONS = ("Parameters", "Other Parameters")

_FMI_SLAVE = (
    "an FMU's slave class: the FMI importer constructs it, with pythonfmu's keyword arguments (instance name, "
    "resources folder, logger), passed through as **kwargs; its variables are its documented interface"
)
ALLOWED: dict[str, str] = {
    # name: why the parameter rule cannot apply
    "fmu_plant.fmi.guarded.GuardedSlave": _FMI_SLAVE,
    "fmu_plant.slave.LayeredInjectionWell": _FMI_SLAVE,
    "controllers.fmu_slave.ControllerFmu": _FMI_SLAVE,
    "controllers.fmu_slave.PIDController": _FMI_SLAVE,
    "controllers.fmu_slave.MPCController": _FMI_SLAVE,
    "controllers.fmu_slave.CascadeController": _FMI_SLAVE,
    "controllers.fmu_slave.FusionController": _FMI_SLAVE,
    "cosim.engines.setpoint_slave.WaterfloodSetpoints": _FMI_SLAVE,
    "cosim.engines.channel_slave.WaterfloodChannel": _FMI_SLAVE,
    "cosim.wavecode.synthetic.main": (
        "a command-line entry point whose docstring is its --help text (argparse description=main.__doc__); "
        "its one parameter, argv, is the command line, described by that help"
    ),
}

PENDING_FILE = Path(__file__).with_name("docstrings_pending.txt")
PENDING = {
    line.strip()
    for line in PENDING_FILE.read_text(encoding="utf-8").splitlines()
    if line.strip() and not line.startswith("#")
}


def public_modules() -> list[str]:
    names = []
    for pkg in PACKAGES:
        names.append(pkg)
        for info in pkgutil.walk_packages([str(ROOT / pkg)], pkg + "."):
            if not any(part.startswith("_") for part in info.name.split(".")):
                names.append(info.name)
    return sorted(names)


def public_objects() -> dict[str, object]:
    """Every public function and class, by the qualified name where it is defined."""
    found: dict[str, object] = {}
    for name in public_modules():
        module = importlib.import_module(name)
        for attr in getattr(module, "__all__", []):
            obj = getattr(module, attr)
            if inspect.isfunction(obj) or inspect.isclass(obj):
                found.setdefault(f"{obj.__module__}.{obj.__qualname__}", obj)
    return dict(sorted(found.items()))


def documented(doc: str, sections: tuple[str, ...] = SECTIONS) -> set[str]:
    """The names a numpy-style docstring documents in ``sections`` (``a, b : float`` documents both)."""
    lines = inspect.cleandoc(doc).splitlines()
    names: set[str] = set()
    inside = False
    for k, line in enumerate(lines):
        underline = k + 1 < len(lines) and re.fullmatch(r"-{3,}", lines[k + 1].strip()) is not None
        if underline and not line.startswith(" "):
            inside = line.strip() in sections
            continue
        if inside and line and not line.startswith(" ") and not re.fullmatch(r"-{3,}", line.strip()):
            head = line.split(" : ")[0] if " : " in line else line.rstrip(":")
            if re.fullmatch(r"\**\w+(\s*,\s*\**\w+)*", head.strip()):
                names.update(n.strip().lstrip("*") for n in head.split(","))
    return names


def _parameters(func) -> list[str]:
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):  # a builtin without a signature
        return []
    # a parameter named _x is a private cache field of a dataclass (init=True so that replace() keeps it)
    return [p for p in sig.parameters if p not in ("self", "cls") and not p.startswith("_")]


def _field_docstrings(cls) -> set[str]:
    """The fields of ``cls`` (and its bases) that have a docstring right below them."""
    names: set[str] = set()
    for klass in cls.__mro__:
        if klass is object or klass.__module__.split(".")[0] not in PACKAGES:
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
        for a, b in itertools.pairwise(body):
            if (
                isinstance(a, ast.AnnAssign)
                and isinstance(a.target, ast.Name)
                and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant)
                and isinstance(b.value.value, str)
                and b.value.value.strip()
            ):
                names.add(a.target.id)
    return names


def problems(obj) -> list[str]:
    """What the object's docstring lacks (empty: nothing)."""
    doc = obj.__dict__.get("__doc__") if inspect.isclass(obj) else obj.__doc__
    if not (doc and doc.strip()):
        return ["no docstring"]
    if inspect.isfunction(obj):
        missing = [p for p in _parameters(obj) if p not in documented(doc)]
        return [f"parameter {p!r} not in its Parameters section" for p in missing]
    init = obj.__init__
    if not inspect.isfunction(init) or init.__module__.split(".")[0] not in (*PACKAGES, "types"):
        if not dataclasses.is_dataclass(obj):
            return []  # a builtin's constructor (exceptions, enums, protocols)
    # an inherited constructor is documented where it is defined (the class that defines __init__)
    owner = next(k for k in obj.__mro__ if "__init__" in k.__dict__)
    have = documented(doc) | documented(init.__doc__ or "") | documented(owner.__dict__.get("__doc__") or "")
    if dataclasses.is_dataclass(obj):
        have |= documented(doc, ("Attributes",)) | _field_docstrings(obj)
    return [f"parameter {p!r} not documented" for p in _parameters(init) if p not in have]


@pytest.fixture(scope="module")
def objects() -> dict[str, object]:
    return public_objects()


@pytest.mark.slow  # imports every public module (about 2 s)
def test_the_check_sees_the_public_api(objects):
    # the names every example and guide uses are in what is checked
    for name in ("cosim.master.run_scenario", "cosim.sweep.run_sweep", "fmu_plant.build.build_fmu"):
        assert name in objects, name
    assert len(objects) > 300


@pytest.mark.parametrize(
    ("doc", "names"),
    [
        (
            "Do.\n\nParameters\n----------\na : int\n    A.\nb, c : float\n\nReturns\n-------\nx : int\n",
            {"a", "b", "c"},
        ),
        ("Do.\n\n    Parameters\n    ----------\n    *args\n        More.\n    **kw : dict\n", {"args", "kw"}),
        ("Do ``a`` with ``b``.\n\nRaises\n------\nValueError\n    Bad a.\n", set()),
        ("Do.\n\nParameters\n----------\na : int\n\nNotes\n-----\nb : a note, not a parameter\n", {"a"}),
    ],
)
def test_documented_reads_numpy_sections(doc, names):
    assert documented(doc) == names


def test_problems_finds_what_is_missing():
    def f(a, b):
        """Sum.

        Parameters
        ----------
        a : float
        """

    def g(a):
        pass

    assert problems(f) == ["parameter 'b' not in its Parameters section"]
    assert problems(g) == ["no docstring"]


@pytest.mark.slow
def test_public_docstrings(objects):
    bad = {name: problems(obj) for name, obj in objects.items() if name not in ALLOWED}
    bad = {name: p for name, p in bad.items() if p}
    new = {name: p for name, p in bad.items() if name not in PENDING}
    fixed = sorted(PENDING - set(bad))
    assert not new, "docstrings to complete (numpy style, a Parameters section):\n" + "\n".join(
        f"  {name}: {'; '.join(p)}" for name, p in new.items()
    )
    assert not fixed, f"{PENDING_FILE.name}: these pass now, take them off the list: {fixed}"


@pytest.mark.slow
def test_lists_name_public_objects(objects):
    assert not (set(ALLOWED) | PENDING) - set(objects), "listed but not public: " + str(
        sorted((set(ALLOWED) | PENDING) - set(objects))
    )
    assert not set(ALLOWED) & PENDING
    passing = sorted(name for name in ALLOWED if not problems(objects[name]))
    assert not passing, f"allowed but they pass the check: take them off ALLOWED: {passing}"
