"""dvc.yaml's stages list all the code they run: the import closure of each stage's modules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"
# the modules each stage's command runs: the `semdrive` command (its own imports per
# subcommand excluded) and the stage's module, or src/train.py's and src/evaluate.py's
CLI = "semdrive.cli"
ENTRIES = {
    "simulate": [CLI, "semdrive.world.simulate", "semdrive.recording.importer"],
    "matching": [CLI, "semdrive.maps.stages"],
    "features": [CLI, "semdrive.maps.stages"],
    "segmentation": [CLI, "semdrive.perception.train_segmentation"],
    "perception": [CLI, "semdrive.perception.cache"],
    "shards": [CLI, "semdrive.dataset.shards"],
    "samples": [CLI, "semdrive.dataset.index"],
    "clusters": [CLI, "semdrive.evaluation.run"],
    "fit": [CLI, "semdrive.evaluation.fit"],
    "baseline": [CLI, "semdrive.evaluation.baseline"],
    "ablation": [CLI, "semdrive.evaluation.ablation"],
    "drive": [CLI, "semdrive.driving.stage"],
    "drive_reference": [CLI, "semdrive.driving.stage"],
    "drive_trivial": [CLI, "semdrive.driving.stage"],
    "report": [CLI, "semdrive.evaluation.report"],
}


def _file(module: str) -> Path | None:
    path = SRC.joinpath(*module.split("."))
    for candidate in (path / "__init__.py", path.with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None


def _imported(path: Path, top_level_only: bool = False) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in tree.body if top_level_only else ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("semdrive"):
            names |= {node.module, *(f"{node.module}.{a.name}" for a in node.names)}
        elif isinstance(node, ast.Import):
            names |= {a.name for a in node.names if a.name.startswith("semdrive")}
    return {n for n in names if _file(n) is not None}


def _closure(modules: list[str]) -> set[Path]:
    seen: set[str] = set()
    todo = list(modules)
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        seen.add(module)
        parts = module.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]
        path = _file(module)
        if path is not None:  # the command's imports inside functions are per subcommand
            todo += _imported(path, top_level_only=module == CLI)
    return {p for p in map(_file, seen) if p is not None}


@pytest.mark.parametrize("stage", sorted(ENTRIES))
def test_stage_deps_cover_the_code_it_imports(stage: str) -> None:
    body = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"][stage]
    deps = [REPO / d for d in body.get("do", body)["deps"] if d.startswith("src/")]
    uncovered = [
        str(path.relative_to(REPO))
        for path in _closure(ENTRIES[stage])
        if path.name != "__init__.py" or path.parent != SRC / "semdrive"
        if not any(path == dep or dep in path.parents for dep in deps)
    ]
    assert not uncovered, f"{stage} runs code dvc.yaml does not list: {uncovered}"


def _config_deps(config: str) -> set[str]:
    """The conf/ paths a primary config composes: itself, the configs its defaults list
    names (recursively) and the groups it picks an option of."""
    path = REPO / "conf" / f"{config}.yaml"
    needed = {f"conf/{config}.yaml"}
    for entry in yaml.safe_load(path.read_text()).get("defaults", []):
        if isinstance(entry, str) and entry != "_self_":
            needed |= _config_deps(entry)
        elif isinstance(entry, dict):
            (group,) = entry
            if not group.startswith(("override ", "hydra")):
                needed.add(f"conf/{group}")
    return needed


@pytest.mark.parametrize("stage", sorted(ENTRIES))
def test_stage_deps_cover_the_config_it_composes(stage: str) -> None:
    body = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"][stage]
    deps = body.get("do", body)["deps"]
    configs = [d.removeprefix("conf/").removesuffix(".yaml") for d in deps
               if d.startswith("conf/") and d.endswith(".yaml") and "/" not in d[5:]]  # fmt: skip
    needed = set().union(*(_config_deps(c) for c in configs)) if configs else set()

    def covered(path: str) -> bool:
        return any(path == d or path.startswith(d.rstrip("/") + "/") or d.startswith(path + "/")
                   for d in deps)  # fmt: skip

    assert configs, f"{stage} lists no conf/<stage>.yaml"
    assert not [p for p in sorted(needed) if not covered(p)], f"{stage}: {sorted(needed)}"
