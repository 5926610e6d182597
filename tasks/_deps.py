"""The code deps of ``dvc.yaml``, computed from the imports of each stage's command.

A stage's command is ``python -m tasks.<name> ...``; the code it runs is that module and every
project module it imports, transitively, function-local imports included (a stage imports most
of its heavy code inside functions), read with :mod:`ast`, so nothing is imported. Importing
``a.b.c`` runs ``a/__init__.py`` and ``a/b/__init__.py`` too, and a name that a package loads on
first use (its ``lazy_getattr`` table) counts as an import of the module that defines it.
Imports under ``if TYPE_CHECKING:`` never run and are left out.

The deps are listed as today's dvc.yaml lists them: the entry module first, then the other
``tasks/`` files, then the package's files, sorted; a subpackage whose every module the stage
imports is listed as its folder. A module that the stage names as a params file (the dataset
stages' ``sketch2minsurf/prompts.py``) is tracked by DVC through the values it reads and is not
a code dep, so that one version's prompt change reruns that version alone.

The ``report`` stage reads the MLflow store, not files; it depends on every metrics file that
the other stages declare (``metrics:`` in dvc.yaml: the headline files) and every uncached JSON
output (the per-test-set ``metrics.json`` and ``summary.json``, ``run.json``), each ``foreach``
stage expanded over its params section, so that ``dvc status`` calls the report stale whenever a
row's numbers change.

Only those lines change: data deps, params, outs and comments stay as they are (the file is
edited through ruamel.yaml's round trip, which DVC itself uses).

Command line, from the repository root::

    python -m tasks._deps --check   # exit 1 and list every stage whose code deps are stale
    python -m tasks._deps --write   # rewrite them (after moving or adding a module)
"""

from __future__ import annotations

import argparse
import ast
import io
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

ROOT = Path(__file__).resolve().parents[1]
#: Top-level names of the project's own code; every other import is a library.
PROJECT = ("sketch2minsurf", "tasks")
#: Stages that depend on the metrics files of every other stage.
REPORT_STAGES = ("report",)
WRITE_COMMAND = "python -m tasks._deps --write"
_ENTRY = re.compile(r"^\s*python\s+-m\s+([A-Za-z_][\w.]*)")
_KEY = "${key}"


class DepsError(ValueError):
    """dvc.yaml or a stage's code cannot be read."""


# --- imports ---------------------------------------------------------------------------------


def module_file(name: str, root: Path = ROOT) -> Path | None:
    """The file of project module ``name`` (``a.b`` -> ``a/b.py`` or ``a/b/__init__.py``), or None."""
    if name.split(".", 1)[0] not in PROJECT:
        return None
    base = root.joinpath(*name.split("."))
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _parents(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts) + 1)]


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (never executed)."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            t = node.test
            if (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
                    isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"):
                for sub in node.body:
                    skip.update(id(n) for n in ast.walk(sub))
    return skip


def lazy_names(path: Path) -> dict[str, str]:
    """A package's ``lazy_getattr(__name__, TABLE)`` table: name -> submodule (relative)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    tables: dict[str, ast.AST] = {}
    for node in tree.body:
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                if isinstance(t, ast.Name) and node.value is not None:
                    tables[t.id] = node.value
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "lazy_getattr" and len(node.args) == 2:
            table = node.args[1]
            table = tables.get(table.id, table) if isinstance(table, ast.Name) else table
            try:
                value = ast.literal_eval(table)
            except ValueError as e:
                raise DepsError(f"{path}: the lazy_getattr table must be a literal dict of name -> submodule") from e
            return {str(k): str(v) for k, v in value.items()}
    return {}


def _resolve_from(module: str, path: Path, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    package = module if _is_package(path) else module.rpartition(".")[0]
    parts = package.split(".")
    if node.level - 1 > len(parts) - 1:
        raise DepsError(f"{path}: relative import beyond the top-level package (line {node.lineno})")
    base = parts[: len(parts) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def direct_imports(module: str, root: Path = ROOT) -> set[str]:
    """The project modules that running ``module`` imports itself (anywhere in its file)."""
    path = module_file(module, root)
    if path is None:
        raise DepsError(f"no project module {module!r} under {root}")
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    skip = _type_checking_nodes(tree)
    found: set[str] = set(_parents(module)[:-1])  # a module's packages run before it
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                found.update(_parents(a.name))
        elif isinstance(node, ast.ImportFrom):
            target = _resolve_from(module, path, node)
            if not target:
                continue
            found.update(_parents(target))
            pkg_file = module_file(target, root)
            lazy = lazy_names(pkg_file) if pkg_file is not None and _is_package(pkg_file) else {}
            for a in node.names:
                if a.name == "*":
                    found.update(f"{target}.{sub}" for sub in lazy.values())
                elif module_file(f"{target}.{a.name}", root) is not None:
                    found.add(f"{target}.{a.name}")
                elif a.name in lazy:
                    found.add(f"{target}.{lazy[a.name]}")
    return {m for m in found if module_file(m, root) is not None and m != module}


def imported_modules(entry: str, root: Path = ROOT) -> set[str]:
    """``entry`` and every project module it imports, transitively."""
    seen: set[str] = set()
    todo = [entry]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        todo.extend(direct_imports(m, root) - seen)
    return seen


def _package_modules(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*.py") if "__pycache__" not in p.parts}


def code_deps(entry: str, root: Path = ROOT, exclude: Iterable[str] = ()) -> list[str]:
    """The dvc.yaml code deps of a stage whose command runs ``python -m entry``."""
    files = {module_file(m, root) for m in imported_modules(entry, root)}
    files.discard(None)
    files -= {root / e for e in exclude}
    entry_file = module_file(entry, root)
    if entry_file is None:
        raise DepsError(f"no module {entry!r} under {root}: a stage's command must run a project module")
    # A subpackage imported whole is one folder dep; the outermost such folder wins.
    listed: set[Path] = set()
    folders: list[Path] = []
    for f in sorted(files, key=lambda p: len(p.parts)):
        if _is_package(f) and f.parent != root / f.parent.relative_to(root).parts[0] and f not in listed:
            mods = _package_modules(f.parent)
            if mods <= files and not any(entry_file == m for m in mods):
                folders.append(f.parent)
                listed |= mods
    rest = sorted(files - listed - {entry_file})
    rel = lambda p: p.relative_to(root).as_posix()  # noqa: E731
    ordered = [rel(entry_file)]
    ordered += [rel(p) for p in rest if p.parts[len(root.parts)] == "tasks"]
    ordered += sorted([rel(p) for p in rest if p.parts[len(root.parts)] != "tasks"] + [rel(p) for p in folders])
    return ordered


def is_code_path(dep: str) -> bool:
    """A dep on the project's code (rather than data)."""
    return dep.split("/", 1)[0] in PROJECT


# --- dvc.yaml --------------------------------------------------------------------------------


def round_trip_yaml():
    """ruamel.yaml's round trip, set up so that dvc.yaml and params.yaml read and write back
    unchanged: comments, key order, flow styles, anchors, quotes and ``null`` stay."""
    from ruamel.yaml import YAML

    y = YAML()
    y.preserve_quotes = True
    y.width = 4096
    y.indent(mapping=2, sequence=4, offset=2)
    y.representer.add_representer(type(None), lambda r, _: r.represent_scalar("tag:yaml.org,2002:null", "null"))
    return y


def _dep_path(dep: Any) -> str:
    return next(iter(dep)) if isinstance(dep, Mapping) else str(dep)


def _params_files(params: Any) -> set[str]:
    """The params files other than params.yaml that a stage names (``- file.py: [names]``)."""
    return {str(k) for p in params or () if isinstance(p, Mapping) for k in p}


def _foreach_keys(stage: Mapping[str, Any], params: Mapping[str, Any], name: str) -> list[str]:
    spec = stage["foreach"]
    if isinstance(spec, str):
        m = re.fullmatch(r"\$\{\s*([\w.]+)\s*\}", spec)
        if not m:
            raise DepsError(f"dvc.yaml stage {name}: foreach {spec!r} is not a ${{section}} of params.yaml")
        value: Any = params
        for part in m.group(1).split("."):
            if not isinstance(value, Mapping) or part not in value:
                raise DepsError(f"dvc.yaml stage {name}: foreach {spec}: params.yaml has no {m.group(1)}")
            value = value[part]
    else:
        value = spec
    return [str(k) for k in (value.keys() if isinstance(value, Mapping) else value)]


def _uncached_json(outs: Any) -> list[str]:
    """The outputs kept out of the cache that are JSON files (a row's per-test-set numbers, its run id)."""
    return [_dep_path(o) for o in outs or () if isinstance(o, Mapping) and _dep_path(o).endswith(".json")
            and (next(iter(o.values())) or {}).get("cache") is False]


def _metrics_files(stages: Mapping[str, Any], params: Mapping[str, Any], skip: Iterable[str]) -> list[str]:
    """Every metrics file the stages declare and every uncached JSON output (the per-test-set
    numbers that the tables also print), foreach stages expanded over their keys."""
    out: list[str] = []
    for name, stage in stages.items():
        if name in skip:
            continue
        body = stage.get("do", stage) if "foreach" in stage else stage
        paths = [_dep_path(m) for m in body.get("metrics") or ()] + _uncached_json(body.get("outs"))
        keys = _foreach_keys(stage, params, name) if "foreach" in stage else [None]
        for path in paths:
            if "${" in path.replace(_KEY, ""):
                raise DepsError(f"dvc.yaml stage {name}: metrics path {path!r} may only use ${{key}}")
            out.extend(path.replace(_KEY, k) if k is not None else path for k in keys)
    return list(dict.fromkeys(out))


@dataclass(frozen=True)
class StageDeps:
    name: str
    listed: list[str]     # the deps dvc.yaml gives now (code, or for a report stage every dep)
    computed: list[str]


def stage_deps(root: Path = ROOT, only: Iterable[str] | None = None) -> tuple[Any, list[StageDeps]]:
    """The parsed dvc.yaml (round trip) and, per stage (of ``only`` when given), its listed and
    computed deps."""
    import yaml

    dvc_yaml, params_yaml = root / "dvc.yaml", root / "params.yaml"
    try:
        doc = round_trip_yaml().load(dvc_yaml.read_text(encoding="utf-8"))
        params = yaml.safe_load(params_yaml.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as e:
        raise DepsError(f"cannot read the pipeline: {' '.join(str(e).split())}") from e
    except Exception as e:  # noqa: BLE001 - ruamel's parser errors share no base class with PyYAML's
        raise DepsError(f"{dvc_yaml}: not valid YAML: {' '.join(str(e).split())}") from e
    stages = (doc or {}).get("stages") or {}
    result = []
    wanted = set(only) if only is not None else None
    for name, stage in stages.items():
        if wanted is not None and name not in wanted:
            continue
        body = stage.get("do", stage) if "foreach" in stage else stage
        cmd = " ".join(str(body.get("cmd") or "").split())
        m = _ENTRY.match(cmd)
        if not m:
            raise DepsError(f"dvc.yaml stage {name}: command {cmd!r} is not `python -m <module> ...`; "
                            "the deps tool reads the entry module from it")
        deps = [_dep_path(d) for d in body.get("deps") or ()]
        computed = code_deps(m.group(1), root, exclude=_params_files(body.get("params")))
        if name in REPORT_STAGES:
            result.append(StageDeps(name, deps, computed + _metrics_files(stages, params, REPORT_STAGES)))
        else:
            result.append(StageDeps(name, [d for d in deps if is_code_path(d)], computed))
    return doc, result


#: The report's table of scores, one line per row (``dvc plots show`` draws it as bars).
SCORES_CSV = "reports/scores.csv"


def computed_plots(params: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The top-level ``plots`` of dvc.yaml: loss and accuracy against the step of every stage of
    every training in ``train_rows``, and the score per row from the report.

    Top-level plots cannot ``foreach`` over a params section, so they are listed out here, and
    ``--write`` rewrites them after rows are added (their files lie inside the trainings' folders).
    """
    from sketch2minsurf.training.params import stage_names

    if not params.get("train_rows"):
        return []  # a pipeline without trainings has nothing to draw
    out: list[dict[str, Any]] = []
    for key, row in (params.get("train_rows") or {}).items():
        recipe = str((row or {}).get("recipe", (params.get("train") or {}).get("recipe", "single")))
        y = {f"data/train/{key}/{stage}/curves.csv": ["loss", "accuracy"] for stage in stage_names(recipe)}
        out.append({f"training {key}": {"template": "linear", "x": "step", "y": y, "title": f"train@{key}: loss and accuracy"}})
    out.append({"score per row": {"template": "bar_horizontal", "x": "score", "y": {SCORES_CSV: "row"},
                                  "title": "Evaluation Score per row (report)"}})
    return out


def _plots_stale(root: Path) -> bool:
    import yaml

    doc = yaml.safe_load((root / "dvc.yaml").read_text(encoding="utf-8")) or {}
    params = yaml.safe_load((root / "params.yaml").read_text(encoding="utf-8")) or {}
    return (doc.get("plots") or []) != computed_plots(params)


def stale(root: Path = ROOT) -> list[StageDeps]:
    """The stages whose deps in dvc.yaml differ from the computed ones (and a ``plots`` entry
    when the top-level plots are not :func:`computed_plots`)."""
    bad = [s for s in stage_deps(root)[1] if s.listed != s.computed]
    if _plots_stale(root):
        bad.append(StageDeps("plots", [], []))
    return bad


def describe(s: StageDeps) -> str:
    if s.name == "plots" and not s.computed:
        return "plots: the top-level plots are not those of train_rows"
    missing = [d for d in s.computed if d not in s.listed]
    extra = [d for d in s.listed if d not in s.computed]
    parts = []
    if missing:
        parts.append(f"missing {', '.join(missing)}")
    if extra:
        parts.append(f"not needed {', '.join(extra)}")
    return f"{s.name}: " + ("; ".join(parts) if parts else "order differs")


def _replace_deps(seq: Any, computed: list[str], keep_data: bool) -> None:
    """``seq`` becomes ``computed`` followed by its data deps (when kept), in place, so the list keeps
    its style; a kept dep keeps its own comment, and the comment after the old last dep (the
    next key's) stays after the new last one."""
    n = len(seq)
    kept = [(seq[i], seq.ca.items.get(i)) for i in range(n) if keep_data and not is_code_path(_dep_path(seq[i]))]
    tail = seq.ca.items.get(n - 1) if n else None
    seq[:] = computed + [item for item, _ in kept]
    comments = {len(computed) + j: c for j, (_, c) in enumerate(kept) if c is not None}
    seq.ca.items.clear()
    seq.ca.items.update(comments)
    if tail is not None and len(seq) - 1 not in comments and (not kept or kept[-1][1] is not tail):
        seq.ca.items[len(seq) - 1] = tail


def write(root: Path = ROOT, stages: Iterable[str] | None = None) -> list[str]:
    """Rewrite the stale deps of ``root/dvc.yaml`` (atomically), of ``stages`` only when given;
    returns the stages changed."""
    from ruamel.yaml.comments import CommentedSeq

    from sketch2minsurf.io import atomic_write_text

    import yaml

    doc, deps = stage_deps(root, stages)
    changed = []
    if _plots_stale(root):  # the plots follow train_rows, whichever stages are rewritten
        params = yaml.safe_load((root / "params.yaml").read_text(encoding="utf-8")) or {}
        doc["plots"] = computed_plots(params)
        changed.append("plots")
    for s in deps:
        if s.listed == s.computed:
            continue
        stage = doc["stages"][s.name]
        body = stage["do"] if "foreach" in stage else stage
        if "deps" not in body:
            body.insert(list(body).index("cmd") + 1, "deps", CommentedSeq())
        _replace_deps(body["deps"], list(s.computed), keep_data=s.name not in REPORT_STAGES)
        changed.append(s.name)
    if changed:
        buf = io.StringIO()
        round_trip_yaml().dump(doc, buf)
        atomic_write_text(root / "dvc.yaml", buf.getvalue())
    return changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="exit 1 when a stage's deps are stale")
    mode.add_argument("--write", action="store_true", help="rewrite the stale deps in dvc.yaml")
    ap.add_argument("--root", default=str(ROOT), help="repository root (dvc.yaml, params.yaml)")
    a = ap.parse_args(argv)
    root = Path(a.root).resolve()
    try:
        if a.check:
            bad = stale(root)
            for s in bad:
                print(describe(s), file=sys.stderr)
            if bad:
                print(f"error: {len(bad)} stage(s) of {root / 'dvc.yaml'} list stale deps; run `{WRITE_COMMAND}`",
                      file=sys.stderr)
                return 1
            print("dvc.yaml: every stage's deps match its imports", file=sys.stderr)
            return 0
        changed = write(root)
        print(f"dvc.yaml: rewrote the deps of {', '.join(changed)}" if changed else "dvc.yaml: deps already up to date",
              file=sys.stderr)
        return 0
    except DepsError as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
