"""MkDocs hooks of the documentation site (``mkdocs.yml``: ``hooks``; this folder is not part of the site).

At build time:

* the examples of ``examples/`` run (each into ``build/docs-examples/<name>/``; a run newer than its script is
  reused, and ``make docs`` removes the folder first, so that its build runs them all against the code of the
  day) and their figures and tables become files of the site, under ``examples/output/<name>/``; a failing
  example fails the build;
* ``<!-- readme: HEADING -->`` in a page is replaced by that section of ``README.md`` (down to the next heading
  of the same level), its links to ``docs/`` rewritten for the page, so the guides reuse the README's text
  instead of a copy of it;
* ``<!-- generated: NAME -->`` is replaced by a table generated from the code (:data:`TABLES`);
* ``<!-- example-csv: NAME/FILE -->`` by the CSV an example wrote, as a table; ``<!-- example-source: NAME
  -->`` and ``<!-- example-stdout: NAME -->`` by the script and what it printed (a snippet directive inside a
  code block would be taken for Python by the code formatter);
* the API reference gets one page per public module (no part of its dotted name starts with ``_``), listing the
  names of its ``__all__``, added to the navigation under "API reference".
"""

from __future__ import annotations

import importlib
import logging
import os
import pkgutil
import posixpath
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
OUTPUT = ROOT / "build" / "docs-examples"
PACKAGES = ("fmu_plant", "controllers", "cosim")
log = logging.getLogger("mkdocs.hooks.site")


def _plant_variables() -> str:
    from fmu_plant.variables import markdown_table

    return markdown_table()


def _controller_variables() -> str:
    from controllers.fmu_variables import FMU_KINDS, MODEL_IDENTIFIERS, markdown_table

    return "\n".join(f"### {MODEL_IDENTIFIERS[k]}\n\n{markdown_table(k)}" for k in FMU_KINDS)


def _setpoint_variables() -> str:
    from cosim.engines.source_fmu import markdown_table

    return markdown_table()


TABLES: dict[str, Callable[[], str]] = {
    "plant-variables": _plant_variables,
    "controller-variables": _controller_variables,
    "setpoint-variables": _setpoint_variables,
}


def public_modules() -> list[str]:
    """Every module of the three packages whose dotted name has no part starting with ``_``, sorted."""
    names = []
    for pkg in PACKAGES:
        names.append(pkg)
        path = [str(ROOT / pkg)]
        for info in pkgutil.walk_packages(path, pkg + "."):
            if not any(part.startswith("_") for part in info.name.split(".")):
                names.append(info.name)
    return sorted(names)


def _exported(module: str) -> list[str]:
    return list(getattr(importlib.import_module(module), "__all__", []))


def _examples() -> list[Path]:
    return sorted(EXAMPLES.glob("*.py"))


def _run_example(script: Path) -> Path:
    out = OUTPUT / script.stem
    stamp = out / ".done"
    if stamp.is_file() and stamp.stat().st_mtime >= script.stat().st_mtime:
        return out
    log.info("running example %s", script.name)
    out.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(
        [sys.executable, str(script), script.stem],  # relative: what it prints names no folder of this machine
        cwd=OUTPUT,
        env={**os.environ, "MPLBACKEND": "Agg"},
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise PluginError(f"example {script.name} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    (out / "stdout.txt").write_text(proc.stdout, encoding="utf-8")
    stamp.touch()
    return out


def on_config(config):
    """The API reference pages into the navigation."""
    pages = [{"Overview": "reference/index.md"}] + [{m: f"reference/{m}.md"} for m in public_modules()]
    for entry in config["nav"]:
        if isinstance(entry, dict) and "API reference" in entry:
            entry["API reference"] = pages
            break
    else:
        raise PluginError("mkdocs.yml: the nav needs an 'API reference' entry")
    return config


def on_files(files, config):
    """Generated pages (the API reference) and the examples' outputs."""
    modules = public_modules()
    rows = ["| module | summary | public names |", "|---|---|---|"]
    for m in modules:
        doc = (importlib.import_module(m).__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
        names = _exported(m)
        summary = doc.replace("|", "\\|")
        rows.append(f"| [`{m}`]({m}.md) | {summary} | {len(names)} |")
        members = "\n".join(f"        - {n}" for n in names) if names else "        []"
        text = f"# `{m}`\n\n::: {m}\n    options:\n      members:\n{members}\n"
        files.append(File.generated(config, f"reference/{m}.md", content=text))
    index = (
        "# API reference\n\nGenerated from the docstrings (numpy style) of every public module: one whose "
        "dotted name has no part starting with `_`. Each page lists the names of the module's `__all__`; "
        "a package re-exports names from its private modules.\n\n" + "\n".join(rows) + "\n"
    )
    files.append(File.generated(config, "reference/index.md", content=index))
    for script in _examples():
        out = _run_example(script)
        for path in sorted(out.rglob("*")):
            if path.suffix in (".png", ".csv", ".txt") and "runs" not in path.relative_to(out).parts:
                uri = f"examples/output/{script.stem}/{path.relative_to(out).as_posix()}"
                files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files


def _readme_section(heading: str, page_dir: str) -> str:
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    level = len(heading) - len(heading.lstrip("#"))
    try:
        start = lines.index(heading)
    except ValueError:
        raise PluginError(f"README.md has no heading {heading!r}") from None
    end = len(lines)
    for k in range(start + 1, len(lines)):
        m = re.match(r"^(#+) ", lines[k])
        if m and len(m.group(1)) <= level:
            end = k
            break
    body = "\n".join(lines[start + 1 : end])

    def link(m: re.Match) -> str:
        return m.group(1) + posixpath.relpath(m.group(2), page_dir or ".") + m.group(3)

    return re.sub(r"(\]\()docs/([^)#\s]+)([)#])", link, body)


def _csv_table(ref: str) -> str:
    import pandas as pd

    name, file = ref.split("/", 1)
    path = OUTPUT / name / file
    if not path.is_file():
        raise PluginError(f"example-csv: {ref}: the example wrote no {file}")
    table = pd.read_csv(path, keep_default_na=False)

    def cell(v) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v).replace("|", "\\|")

    head = "| " + " | ".join(map(str, table.columns)) + " |"
    rule = "|" + "---|" * len(table.columns)
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in table.itertuples(index=False)]
    return "\n".join([head, rule, *body]) + "\n"


def _source(name: str) -> str:
    path = EXAMPLES / f"{name}.py"
    if not path.is_file():
        raise PluginError(f"example-source: no examples/{name}.py")
    return "```python\n" + path.read_text(encoding="utf-8") + "```\n"


def _stdout(name: str) -> str:
    path = OUTPUT / name / "stdout.txt"
    if not path.is_file():
        raise PluginError(f"example-stdout: examples/{name}.py has not run")
    return "```text\n" + path.read_text(encoding="utf-8") + "```\n"


def on_page_markdown(markdown, *, page, **_):
    """The README sections, the generated tables and the examples' CSVs into the page."""
    page_dir = posixpath.dirname(page.file.src_uri)

    def readme(m: re.Match) -> str:
        return _readme_section(m.group(1).strip(), page_dir)

    def table(m: re.Match) -> str:
        name = m.group(1).strip()
        if name not in TABLES:
            raise PluginError(f"{page.file.src_uri}: no generated table {name!r}; known: {sorted(TABLES)}")
        return TABLES[name]()

    markdown = re.sub(r"<!-- readme: (.+?) -->", readme, markdown)
    markdown = re.sub(r"<!-- generated: (.+?) -->", table, markdown)
    markdown = re.sub(r"<!-- example-csv: (.+?) -->", lambda m: _csv_table(m.group(1).strip()), markdown)
    markdown = re.sub(r"<!-- example-source: (\w+) -->", lambda m: _source(m.group(1)), markdown)
    return re.sub(r"<!-- example-stdout: (\w+) -->", lambda m: _stdout(m.group(1)), markdown)
