"""The package layers of docs/ARCHITECTURE.md, checked on the source: every import of every
module (read with ``ast``, so nothing is imported and a lazy import inside a function counts
as much as one at the top) goes in an allowed direction, and no package's modules import
each other in a circle."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("model", "mapmatch", "service")

#: Layer -> the layers its modules may import (besides the standard library and third-party
#: packages). ``service`` alone is the shared composition at the top of the package
#: (``localize``, ``settings``, ``errors``, ``inference``, ``track_token``, ``rounding``).
ALLOWED: dict[str, frozenset[str]] = {
    "model": frozenset({"model"}),
    "mapmatch": frozenset({"mapmatch"}),
    "service": frozenset({"service", "model", "mapmatch"}),
    "service.http": frozenset({"service.http", "service", "model", "mapmatch"}),
    "service.batch": frozenset({"service.batch", "service", "model", "mapmatch"}),
    "service.datagen": frozenset({"service.datagen", "service", "model", "mapmatch"}),
    "service.commands": frozenset(
        {
            "service.commands",
            "service.http",
            "service.batch",
            "service.datagen",
            "service",
            "model",
            "mapmatch",
        }
    ),
}
_SUBLAYERS = ("http", "batch", "datagen", "commands")


def layer(module: str) -> str | None:
    """The layer of a first-party module; None for the standard library and third parties."""
    parts = module.split(".")
    if parts[0] in ("model", "mapmatch"):
        return parts[0]
    if parts[0] != "service":
        return None
    if len(parts) > 1 and parts[1] in _SUBLAYERS:
        return f"service.{parts[1]}"
    if len(parts) > 1 and parts[1] == "cli":  # the command table: the commands' layer
        return "service.commands"
    return "service"


def module_sources(root: Path = ROOT) -> dict[str, str]:
    """``{dotted module name: source}`` of every module of :data:`PACKAGES` under ``root``."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path.read_text(encoding="utf-8")
    return out


def imports(module: str, source: str, known: set[str]) -> set[str]:
    """First-party modules that ``module`` imports anywhere in ``source`` (top level,
    functions, ``TYPE_CHECKING`` blocks); ``from pkg import name`` counts as
    ``pkg.name`` where that is a module of ``known``."""
    is_pkg = module in {k.rpartition(".")[0] for k in known}
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against this module's package
                pkg = module.split(".")
                pkg = pkg if is_pkg else pkg[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join([*pkg, base] if base else pkg)
            names = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names
            ]
        else:
            continue
        out |= {n for n in names if layer(n) is not None}
    return out


def violations(sources: dict[str, str]) -> list[str]:
    """``"a -> b"`` for every import of ``b`` by ``a`` that :data:`ALLOWED` forbids."""
    known = set(sources)
    bad = []
    for mod, src in sorted(sources.items()):
        for dep in sorted(imports(mod, src, known)):
            if layer(dep) not in ALLOWED[layer(mod)]:
                bad.append(f"{mod} ({layer(mod)}) -> {dep} ({layer(dep)})")
    return bad


def cycles(sources: dict[str, str], package: str) -> list[list[str]]:
    """Import circles among the modules of ``package`` (a package's ``__init__`` left out:
    it re-exports its modules, which may import their siblings through it)."""
    known = set(sources)
    mods = [m for m in sources if m.startswith(f"{package}.") and m not in _packages(known)]
    graph = {m: {d for d in imports(m, sources[m], known) if d in mods and d != m} for m in mods}
    found, state = [], {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = "open"
        for d in sorted(graph[m]):
            if state.get(d) == "open":
                found.append([*path[path.index(d) :], d])
            elif d not in state:
                visit(d, [*path, d])
        state[m] = "done"

    for m in sorted(mods):
        if m not in state:
            visit(m, [m])
    return found


def _packages(known: set[str]) -> set[str]:
    return {k.rpartition(".")[0] for k in known if "." in k}


def test_layers__tree_has_no_forbidden_import() -> None:
    assert violations(module_sources()) == []


def test_layers__every_module_has_a_layer() -> None:
    mods = module_sources()
    assert len(mods) > 100
    assert all(layer(m) in ALLOWED for m in mods)


def test_layers__every_folder_is_a_package() -> None:
    # setuptools' find_packages (pyproject.toml) ships only folders with an __init__.py
    folders = {p.parent for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    assert (
        sorted(str(f.relative_to(ROOT)) for f in folders if not (f / "__init__.py").is_file()) == []
    )


def test_layers__forbidden_directions_are_caught() -> None:
    known = {
        "mapmatch.hdmap": "",
        "model.network": "",
        "service.localize": "",
        "service.http.app": "",
        "service.batch.correct": "",
        "service.datagen.drive": "",
    }
    cases = {
        "mapmatch.bad": "def f():\n    from service.localize import Localizer\n",
        "model.bad": "import mapmatch.hdmap\n",
        "service.batch.bad": "from service.http import app\n",
        "service.datagen.bad": "from service.batch.correct import X\n",
        "service.bad": "from .http.app import create_app\n",
        "service.http.bad": "from ..datagen import drive\n",
    }
    for mod, src in cases.items():
        assert len(violations({**known, mod: src})) == 1, mod
    allowed = {
        "service.commands.ok": "from service.http.app import create_app\nimport service.batch\n",
        "service.datagen.ok": "from mapmatch.carriageway import Centerline\nimport model\n",
        "service.http.ok": "from service import errors\n",
    }
    assert violations({**known, **allowed}) == []


def test_cycles__none_within_a_package() -> None:
    sources = module_sources()
    assert {p: cycles(sources, p) for p in PACKAGES} == {p: [] for p in PACKAGES}


def test_cycles__a_circle_is_caught() -> None:
    sources = {
        "mapmatch": "from mapmatch.hdmap import HDMap\n",
        "mapmatch.hdmap": "from mapmatch.loading import read_raw_map\n",
        "mapmatch.loading": "def f():\n    from mapmatch.hdmap import HDMap\n",
    }
    assert cycles(sources, "mapmatch") == [["mapmatch.hdmap", "mapmatch.loading", "mapmatch.hdmap"]]
