"""The packages' imports point one way: nets <- common <- agdqn <- (zoo, visualize, experiments); uav_env alone."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def imported_modules(path: Path) -> set[str]:
    """Every module a file imports, at any depth (lazy imports inside functions count too)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return found


def imports_of(package: str, exclude: tuple[str, ...] = ()) -> dict[str, set[str]]:
    files = sorted((ROOT / package.replace(".", "/")).rglob("*.py"))
    out = {}
    for path in files:
        rel = path.relative_to(ROOT).as_posix()
        if any(rel.startswith(prefix) for prefix in exclude):
            continue
        out[rel] = imported_modules(path)
    return out


def offenders(package: str, forbidden: tuple[str, ...], exclude: tuple[str, ...] = ()) -> list[str]:
    return [
        f"{path} imports {module}"
        for path, modules in imports_of(package, exclude).items()
        for module in sorted(modules)
        if any(module == name or module.startswith(name + ".") for name in forbidden)
    ]


# The old-location modules of release 0.1.0 only re-export; they import nothing but the new modules.
NETS_COMPAT = tuple(
    f"sb3_agdqn/nets/{name}.py"
    for name in ("attention", "emission", "encoders", "extraction", "gating", "glimpse", "glimpse_network", "q_network")
)


# The users of the algorithm: nothing below them imports them.
TOOLS = ("sb3_agdqn.experiments", "sb3_agdqn.zoo", "sb3_agdqn.visualize", "sb3_agdqn.frames")


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("uav_env", ("sb3_agdqn",)),
        ("sb3_agdqn.nets", ("sb3_agdqn.common", "sb3_agdqn.agdqn", "sb3_agdqn.experiments", "sb3_agdqn.zoo")),
        ("sb3_agdqn.common", ("sb3_agdqn.agdqn", *TOOLS)),
        ("sb3_agdqn.agdqn", TOOLS),
    ],
)
def test_package_does_not_import(package, forbidden):
    assert offenders(package, forbidden) == []


def test_buffers_and_losses_know_no_network():
    for name in ("sequence_buffer", "sum_tree", "targets", "distributional", "type_aliases"):
        modules = imported_modules(ROOT / f"sb3_agdqn/common/{name}.py")
        assert not [m for m in modules if m.startswith("sb3_agdqn.nets")], name


def test_compat_modules_only_reexport():
    for rel in NETS_COMPAT:
        modules = imported_modules(ROOT / rel)
        assert modules and all(m.startswith("sb3_agdqn.nets.") for m in modules), rel


def test_no_cycle_between_packages():
    """Package-level graph over sb3_agdqn's subpackages (and uav_env) has no cycle."""
    packages = ["uav_env", "sb3_agdqn.nets", "sb3_agdqn.common", "sb3_agdqn.agdqn", "sb3_agdqn.experiments"]

    def owner(module: str) -> str | None:
        return next((p for p in packages if module == p or module.startswith(p + ".")), None)

    edges: dict[str, set[str]] = {p: set() for p in packages}
    for package in packages:
        for modules in imports_of(package).values():
            for module in modules:
                target = owner(module)
                if target is not None and target != package:
                    edges[package].add(target)

    def reaches(start: str, goal: str, seen: set[str]) -> bool:
        return any(n == goal or (n not in seen and reaches(n, goal, seen | {n})) for n in edges[start])

    assert [p for p in packages if reaches(p, p, set())] == []
