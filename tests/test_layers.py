"""The package's shape: no module imports from a layer above its own, and modules stay readable.

Layers, lowest first (docs/design.md, "Where the code lives"). A module may import its own layer and
the layers below; the package's ``__init__`` (which registers every type) may import anything.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "lerobot_ximitator"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("features", "pose", "threads", "mujoco_gl", "stats"),  # names and maths, no package imports
    ("observation", "encoders"),  # observations; the point-cloud encoders
    (
        "core",
        "processing",
        "depth_step",
        "cards",
        "eval_check",
    ),  # the shared X- core; processor steps; Hub card text
    ("envs",),  # the env types (observation builder + task tables)
    ("data",),  # writer, recorder, converters, data windows
    ("policies",),  # the policy types
    ("diagnostics", "animation", "labels"),  # pose diagnostics; episode animations; the pose labeller
    ("cli",),  # the commands
)
MAX_LINES = 450
LONG_ON_PURPOSE = "Long on purpose:"
"""A module over MAX_LINES says why in its docstring, after these words."""


def layer_of(module: str) -> int:
    """``lerobot_ximitator.envs.tasks`` -> the index of the layer of ``envs``."""
    top = module.split(".")[1]
    for i, names in enumerate(LAYERS):
        if top in names:
            return i
    raise AssertionError(f"{module}: its top-level name {top!r} is in no layer of tests/test_layers.py")


def package_modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def imported_modules(path: Path, module: str) -> set[str]:
    """Every ``lerobot_ximitator.*`` module ``path`` imports, at the top or inside a function."""
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found |= {f"{target}.{a.name}" for a in node.names}  # `from pkg import module`
    modules = package_modules()
    return {m for m in found if m.startswith("lerobot_ximitator.") and m in modules}


def test_every_module_belongs_to_a_layer():
    for module in package_modules():
        if module != "lerobot_ximitator":
            layer_of(module)


def test_no_module_imports_from_a_layer_above_its_own():
    upward = []
    for module, path in package_modules().items():
        if module == "lerobot_ximitator":
            continue  # the registration root imports every layer
        for target in imported_modules(path, module):
            if target != "lerobot_ximitator" and layer_of(target) > layer_of(module):
                upward.append(f"{module} imports {target} ({LAYERS[layer_of(target)][0]}... is above)")
    assert not upward, "imports that run up a layer:\n  " + "\n  ".join(upward)


def test_long_modules_say_why():
    long = []
    for module, path in package_modules().items():
        lines = path.read_text().count("\n")
        doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        if lines > MAX_LINES and LONG_ON_PURPOSE not in doc:
            long.append(f"{module}: {lines} lines")
    assert not long, f"modules over {MAX_LINES} lines without '{LONG_ON_PURPOSE}' in the docstring: {long}"


def test_the_layer_check_sees_lazy_and_relative_imports(tmp_path):
    """The checker itself: a function-level import and a relative one are both found."""
    pkg = tmp_path / "lerobot_ximitator" / "envs"
    pkg.mkdir(parents=True)
    probe = pkg / "probe.py"
    probe.write_text(
        "def f():\n    from lerobot_ximitator.policies.dp3 import modeling_dp3\n\nfrom ..core import history\n"
    )
    found = imported_modules(probe, "lerobot_ximitator.envs.probe")
    assert "lerobot_ximitator.policies.dp3.modeling_dp3" in found
    assert "lerobot_ximitator.core.history" in found
