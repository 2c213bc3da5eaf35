"""The import layers of ARCHITECTURE.md, enforced: `device/` never imports `rig/`, `firmware/`
imports neither, and within `rig/` imports point down the table only (a module may import its
own layer and the layers below it). Every import counts: module-level, in a function, under
TYPE_CHECKING. The table itself is read from ARCHITECTURE.md (the one owner of the layering):
its rows, top to bottom, and the backticked `rig/...` paths of each row's modules column.

A failure names the importing file and line, the import and both layers. Fix the import, or,
where the new dependency is right, move the module to its true row of the table.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support.paths import ROOT

ARCHITECTURE = ROOT / "ARCHITECTURE.md"
# The lowest rig layer that may use the armature link (the driver, the recordings): the live
# pipeline and everything above it. Formats and below are device-agnostic.
LOWEST_DEVICE_USER = "live pipeline"


@dataclass(frozen=True)
class Import:
    """`importer` (a dotted module name, in `path` at `line`) imports module `target`."""

    importer: str
    path: Path
    line: int
    target: str

    def __str__(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}: {self.importer} imports {self.target}"


def read_layers() -> list[tuple[str, tuple[str, ...]]]:
    """ARCHITECTURE.md's layer table, top to bottom: (layer name, the dotted module prefixes of
    its `rig/` paths). Rows without rig paths (the armature link, the firmware) are left out."""
    text = ARCHITECTURE.read_text(encoding="utf-8")
    section = text.split("## Layers", 1)[1].split("\n## ", 1)[0]
    layers = []
    for row in section.splitlines():
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        if not row.startswith("|") or len(cells) != 3 or set(cells[0]) <= {"-", " "}:
            continue
        name, modules, _ = cells
        paths = re.findall(r"`(rig/[^`]*)`", modules)
        prefixes = tuple(
            re.sub(r"(/__init__\.py|/\*\.py|\.py|/)$", "", p).replace("/", ".") for p in paths
        )  # rig/commands/*.py, rig/session/, rig/cli.py, rig/__init__.py -> rig.commands,
        # rig.session, rig.cli, rig
        if prefixes and name != "layer":
            layers.append((name, prefixes))
    return layers


LAYERS = read_layers()
RANK = {name: i for i, (name, _) in enumerate(LAYERS)}  # 0 is the top (the CLI)


def layer_of(module: str) -> str | None:
    """The layer of a dotted rig module: the row with the longest prefix of it."""
    best: tuple[int, str] | None = None
    for name, prefixes in LAYERS:
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and (
                best is None or len(prefix) > best[0]
            ):
                best = (len(prefix), name)
    return None if best is None else best[1]


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(top: str) -> list[Import]:
    """Every import of a module of rig, device or firmware by the Python files under `top`
    (relative imports resolved; `from package import name` is `package.name` when that is a
    module, else `package`)."""
    files = sorted((ROOT / top).rglob("*.py"))
    known = {
        module_name(p) for t in ("rig", "device", "firmware") for p in (ROOT / t).rglob("*.py")
    }
    found = []
    for path in files:
        importer = module_name(path)
        package = importer if path.name == "__init__.py" else importer.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join([*anchor, *([base] if base else [])])
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.append(sub if sub in known else base)
            for target in targets:
                if target.split(".")[0] in ("rig", "device", "firmware"):
                    found.append(Import(importer, path, node.lineno, target))
    return found


def test_the_table_is_read() -> None:
    names = [name for name, _ in LAYERS]
    assert names[0] == "CLI" and "live pipeline" in names and names[-1] == "foundation", names
    assert layer_of("rig.live.pipeline") == "live pipeline"
    assert layer_of("rig.commands.view") == "CLI"
    assert layer_of("rig.transforms") == "math"


def test_every_rig_module_has_a_layer() -> None:
    orphans = [
        str(p.relative_to(ROOT))
        for p in sorted((ROOT / "rig").rglob("*.py"))
        if layer_of(module_name(p)) is None
    ]
    assert not orphans, f"in no row of ARCHITECTURE.md's layer table: {orphans}"


def test_device_never_imports_rig() -> None:
    bad = [str(i) for i in imports("device") if i.target.split(".")[0] == "rig"]
    assert not bad, "device/ must not import rig/:\n" + "\n".join(bad)


def test_firmware_imports_neither_device_nor_rig() -> None:
    bad = [str(i) for i in imports("firmware") if i.target.split(".")[0] in ("device", "rig")]
    assert not bad, "firmware/ shares no code with the host:\n" + "\n".join(bad)


def test_rig_imports_point_down() -> None:
    bad = []
    for i in imports("rig"):
        if i.target.split(".")[0] != "rig":
            continue
        own, other = layer_of(i.importer), layer_of(i.target)
        if own is not None and other is not None and RANK[other] < RANK[own]:
            bad.append(f"{i}: {own} layer imports the {other} layer above it")
    assert not bad, "imports against ARCHITECTURE.md's layers:\n" + "\n".join(bad)


def test_only_the_live_pipeline_and_above_use_the_armature_link() -> None:
    lowest = RANK[LOWEST_DEVICE_USER]
    bad = []
    for i in imports("rig"):
        own = layer_of(i.importer)
        if i.target.split(".")[0] == "device" and own is not None and RANK[own] > lowest:
            bad.append(f"{i}: the {own} layer knows nothing of the armature link")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    "importer, source, words",
    [
        ("device/driver.py", "from rig.skeleton import Skeleton\n", "must not import rig"),
        ("rig/skeleton.py", "def f():\n    from rig.live import LivePipeline\n", "above it"),
        ("rig/kernels.py", "from . import skeleton\n", "kinematics layer above"),
        ("rig/formats/bvh.py", "import device.topology\n", "knows nothing"),
        ("firmware/lib/armature/hub.py", "import device.framing\n", "no code with the host"),
    ],
)
def test_a_violating_import_fails(tmp_path, monkeypatch, importer, source, words) -> None:
    """Each check catches the import it is there for (the checked tree with one file made to
    import what it must not)."""
    original = Path.read_text

    def read_text(self: Path, *args, **kwargs) -> str:
        text = original(self, *args, **kwargs)
        return text + "\n" + source if self == ROOT / importer else text

    monkeypatch.setattr(Path, "read_text", read_text)
    checks = [
        test_device_never_imports_rig,
        test_firmware_imports_neither_device_nor_rig,
        test_rig_imports_point_down,
        test_only_the_live_pipeline_and_above_use_the_armature_link,
    ]
    failures = []
    for check in checks:
        try:
            check()
        except AssertionError as exc:
            failures.append(str(exc))
    assert any(words in f and importer in f for f in failures), failures
