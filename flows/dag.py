"""The DVC stage graph as the flows see it: stages in run order, their outputs, and their roles.

Nothing here knows Prefect. The graph comes from DVC itself (``dvc.repo.Repo(root).index``,
the same graph ``dvc dag`` draws), so ``dvc.yaml`` stays the one definition of the DAG: a stage
added there is run by the ``train-eval`` flow with no change here. The only thing the flows
need to be told is a stage's *role*, for the ``reevaluate`` flow and for the Markdown artifact:
``EVALUATION_STAGES`` and ``REPORT_STAGES`` list stage names or ``foreach`` group names (the part
of ``evaluate@v4_2`` before the ``@``). A later stage wires in by adding its name to one of them
(``REPORT_STAGES`` is defined in ``tasks/_deps.py``, which also gives those stages their deps).

Also here: the command line and environment for running ``dvc`` with the project's interpreter,
reading ``dvc repro``'s outcome for a stage, and the params overlay (a YAML file deep-merged
into ``params.yaml``, comments and anchors kept) by which a deployment selects a profile such
as the GPU one.
"""

from __future__ import annotations

import io
import os
import re
import sys
from copy import deepcopy
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import yaml
from ruamel.yaml.comments import CommentedMap, CommentedSeq
from ruamel.yaml.error import YAMLError as RoundTripError

from sketch2minsurf.io import atomic_write_text
from tasks._deps import REPORT_STAGES, round_trip_yaml, write as write_deps

# Roles, by stage name or foreach group. Evaluation stages are re-run per ablation row by the
# `reevaluate` flow (`<group>@<row>`); report stages are re-run after them, and the Markdown
# file among a report stage's outputs is published as the flows' artifact. REPORT_STAGES lives
# with the deps tool, which makes those stages depend on every metrics file.
EVALUATION_STAGES: tuple[str, ...] = ("evaluate", "decode_predictions", "baseline")


class DagError(ValueError):
    """The pipeline cannot be read, or a requested stage or row is not in it."""


@dataclass(frozen=True)
class Stage:
    """One DVC pipeline stage: its name as ``dvc repro`` takes it and what it writes."""

    name: str
    outs: tuple[str, ...]
    metrics: tuple[str, ...]
    upstream: tuple[str, ...]
    cmd: str = ""  # as DVC resolved it (foreach keys and ${...} filled in)
    persist: tuple[str, ...] = ()  # outputs DVC keeps in place before the command runs

    @property
    def group(self) -> str:
        """The stage's name without its ``foreach`` key: ``dataset`` for ``dataset@v1``."""
        return self.name.split("@", 1)[0]

    @property
    def key(self) -> str | None:
        """The ``foreach`` key (an ablation row, a dataset version), or None."""
        return self.name.split("@", 1)[1] if "@" in self.name else None


def read_stages(root: str | os.PathLike[str] = ".") -> list[Stage]:
    """Every stage with a command, in an order that runs each after its upstream stages.

    Among stages that are ready at the same time the order is that of ``dvc.yaml``, so a run's
    log reads like the file.
    """
    try:
        from dvc.repo import Repo
    except ImportError as e:
        raise DagError("dvc is not installed; run scripts/setup.sh (extra 'data')") from e
    root = Path(root).resolve()

    def name(stage: Any) -> str:
        # As `dvc repro` takes it from the root: DVC's own `addressing` is relative to the cwd.
        where = Path(stage.path).resolve().parent
        return stage.name if where == root else f"{os.path.relpath(stage.path, root)}:{stage.name}"

    try:
        with Repo(os.fspath(root)) as repo:
            index = repo.index
            listed = [s for s in index.stages if getattr(s, "cmd", None)]
            graph = index.graph
            # DVC's graph points from a stage to the stages it depends on.
            upstream = {name(s): {name(d) for d in graph.successors(s) if getattr(d, "cmd", None)} for s in listed}
            info = {
                name(s): (
                    tuple(o.def_path for o in s.outs),
                    tuple(o.def_path for o in s.outs if o.metric),
                    " && ".join(s.cmd) if isinstance(s.cmd, list) else str(s.cmd),
                    tuple(o.def_path for o in s.outs if o.persist),
                )
                for s in listed
            }
            order_in_file = [name(s) for s in listed]
    except Exception as e:  # noqa: BLE001 - DVC raises many types; one line with the fix
        raise DagError(f"cannot read the DVC pipeline in {root}: {' '.join(str(e).split())} "
                       "(run from the repository root, or fix dvc.yaml)") from e
    order = _stable_toposort(order_in_file, upstream)
    return [Stage(n, info[n][0], info[n][1], tuple(sorted(upstream[n], key=order.index)), info[n][2], info[n][3])
            for n in order]


def _stable_toposort(names: Sequence[str], upstream: Mapping[str, set[str]]) -> list[str]:
    """Kahn's algorithm, always taking the first ready stage in file order."""
    done: list[str] = []
    left = list(names)
    while left:
        ready = next((n for n in left if upstream[n] <= set(done)), None)
        if ready is None:  # DVC rejects cycles itself; this guards a graph read mid-edit
            raise DagError(f"the DVC pipeline has a cycle among {', '.join(left)}; fix dvc.yaml")
        done.append(ready)
        left.remove(ready)
    return done


def with_upstream(stages: Sequence[Stage], targets: Iterable[str]) -> list[Stage]:
    """The target stages and everything they depend on, in run order.

    A target may be a stage name (``dataset@v1``) or a ``foreach`` group (``dataset``).
    """
    by_name = {s.name: s for s in stages}
    wanted: set[str] = set()
    todo: list[str] = []
    for t in targets:
        hits = [s.name for s in stages if s.name == t or s.group == t]
        if not hits:
            raise DagError(f"no stage {t!r} in dvc.yaml; stages: {', '.join(s.name for s in stages)}")
        todo.extend(hits)
    while todo:
        n = todo.pop()
        if n not in wanted:
            wanted.add(n)
            todo.extend(by_name[n].upstream)
    return [s for s in stages if s.name in wanted]


def in_role(stages: Sequence[Stage], groups: Iterable[str]) -> list[Stage]:
    """The stages whose name or foreach group is one of ``groups``, in run order."""
    gs = set(groups)
    return [s for s in stages if s.name in gs or s.group in gs]


def evaluation_stages(stages: Sequence[Stage]) -> list[Stage]:
    """The evaluation stages; raises :class:`DagError` naming the missing stage when there are none."""
    evals = in_role(stages, EVALUATION_STAGES)
    if not evals:
        raise DagError(f"reevaluate: dvc.yaml has no evaluation stage yet (looked for {', '.join(EVALUATION_STAGES)}); "
                       "add it to dvc.yaml, or name it in EVALUATION_STAGES in flows/dag.py")
    return evals


def reevaluation_plan(stages: Sequence[Stage], rows: Sequence[str]) -> tuple[list[Stage], set[str]]:
    """The stages a re-evaluation of ``rows`` runs, and those of them it forces.

    Forced: every evaluation stage of those rows and every report stage. Run too, unforced: what
    they depend on, which DVC skips when up to date (a stale model is retrained, as ``dvc repro``
    would). Raises :class:`DagError` when the pipeline has no evaluation stage or a row is unknown.
    """
    evals = evaluation_stages(stages)
    known = sorted({s.key for s in evals if s.key})
    missing = [r for r in rows if r not in known]
    if not rows or missing:
        raise DagError(f"reevaluate: unknown row(s) {', '.join(missing or rows) or '(none given)'}; "
                       f"rows with evaluation stages: {', '.join(known) or 'none'}")
    force = {s.name for s in evals if s.key in rows} | {s.name for s in in_role(stages, REPORT_STAGES)}
    return with_upstream(stages, force), force


def resolve_rows(root: str | os.PathLike[str], rows: Sequence[str]) -> list[str]:
    """Row keys for ``rows`` given as keys (``v4_2``) or as the table's names (``v4.2``).

    The names come from the ``rows`` and ``baselines`` sections of ``root/params.yaml``; a
    string that is neither is passed on unchanged, for :func:`reevaluation_plan` to report.
    """
    try:
        params = yaml.safe_load((Path(root) / "params.yaml").read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError):
        return list(rows)
    by_name: dict[str, str] = {}
    for section in ("rows", "baselines"):
        for key, entry in (params.get(section) or {}).items():
            if isinstance(entry, Mapping) and entry.get("name") is not None:
                by_name.setdefault(str(entry["name"]), key)
    keys = set((params.get("rows") or {})) | set((params.get("baselines") or {}))
    return [r if r in keys else by_name.get(r, r) for r in rows]


# --- running dvc ---------------------------------------------------------------------------


def dvc_command(*args: str) -> list[str]:
    """``python -m dvc ARGS`` with this interpreter, so a worker needs no dvc on its PATH."""
    return [sys.executable, "-m", "dvc", *args]


def dvc_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment for ``dvc``: this interpreter's bin first (stage commands call ``python``),
    no telemetry from any tool even when the worker was started without ``scripts/env.sh``."""
    env = dict(os.environ if base is None else base)
    bindir = str(Path(sys.executable).parent)
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    for k, v in {
        "MLFLOW_DISABLE_TELEMETRY": "true",
        "DO_NOT_TRACK": "1",
        "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
        "DVC_NO_ANALYTICS": "1",
    }.items():
        env.setdefault(k, v)
    return env


def repro_outcome(stage: str, output: str) -> str:
    """What ``dvc repro -s STAGE`` did, from its output: ``ran``, ``restored`` or ``unchanged``."""
    if f"Running stage '{stage}'" in output:
        return "ran"
    if f"Stage '{stage}' is cached" in output:
        return "restored"  # outputs checked out from DVC's run cache
    return "unchanged"


#: The lines ``dvc repro`` and ``dvc commit`` print around a stage's own output: the stage
#: banner, the lock file and the git/autostage/push hints. A stage's log shows what is left.
_DVC_NOISE = re.compile(
    r"^(Running stage '.*':|Stage '.*' didn't change, skipping|Stage '.*' is cached - skipping run, checking out outputs"
    r"|Data and pipelines are up to date\.|(Generating|Updating) lock file '.*'|To track the changes with git, run:"
    r"|git add .*|To enable auto staging, run:|dvc config core\.autostage true"
    r"|Use `dvc push` to send your updates to remote storage\.)$"
)


def stage_output(stage: str, output: str) -> str:
    """The stage's own lines of ``dvc repro``'s output: without DVC's banner, the command echo
    that follows it, the lock-file lines and the hints after them."""
    kept: list[str] = []
    after_banner = False
    for line in output.splitlines():
        text = line.strip()
        if text.startswith(f"Running stage '{stage}'"):
            after_banner = True
            continue
        if after_banner and text.startswith("> "):
            continue  # DVC echoes the stage's command (one line per command of a list)
        after_banner = False
        if text and not _DVC_NOISE.match(text):
            kept.append(line.rstrip())
    return "\n".join(kept)


def is_lock_error(output: str) -> bool:
    """True when dvc failed only because another dvc process held the repository lock."""
    return "Unable to acquire lock" in output  # DVC's own message (dvc.lock.FAILED_TO_LOCK_MESSAGE)


# --- params overlay ------------------------------------------------------------------------


def merge_params(base: Mapping[str, Any], overlay: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``overlay`` merged in by the settings' one rule (:func:`sketch2minsurf.settings.overlay`)."""
    from sketch2minsurf.settings import overlay as deep_merge

    return deep_merge(base, overlay)


#: What a value that an overlay puts into a stage command may be: a plain name (a row, a model,
#: a version), so the command keeps its program, its flags and its paths under data/.
PLAIN_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_INTERPOLATION = re.compile(r"\$\{\s*([^}]*?)\s*\}")


def _lookup(tree: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        if not isinstance(tree, Mapping) or part not in tree:
            return None
        tree = tree[part]
    return tree


def _remote_code_paths(tree: Any, prefix: str = "") -> dict[str, Any]:
    """``{dotted path: value}`` of every ``trust_remote_code`` key in ``tree``."""
    found: dict[str, Any] = {}
    if isinstance(tree, Mapping):
        for k, v in tree.items():
            path = f"{prefix}.{k}" if prefix else str(k)
            if k == "trust_remote_code":
                found[path] = v
            found.update(_remote_code_paths(v, path))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            found.update(_remote_code_paths(v, f"{prefix}[{i}]"))
    return found


def _command_values(dvc: Mapping[str, Any], params: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """``(where, value)`` of everything ``params`` puts into the stage commands of ``dvc.yaml``:
    the foreach keys and the ``${item.*}`` / ``${key}`` / ``${section.*}`` values."""
    out: list[tuple[str, Any]] = []
    for name, st in (dvc.get("stages") or {}).items():
        if not isinstance(st, Mapping):
            continue
        body = st.get("do", st)
        cmd = body.get("cmd") if isinstance(body, Mapping) else None
        cmds = " ".join(cmd) if isinstance(cmd, list) else str(cmd or "")
        refs = _INTERPOLATION.findall(cmds)
        items: list[tuple[str, Any]] = [("", None)]
        fe = st.get("foreach")
        if isinstance(fe, str):
            m = _INTERPOLATION.fullmatch(fe.strip())
            seq = _lookup(params, m.group(1)) if m else None
            if isinstance(seq, Mapping):
                items = list(seq.items())
            elif isinstance(seq, list):
                items = [(str(i), v) for i, v in enumerate(seq)]
            else:
                items = []
            for key, _ in items:
                out.append((f"{name}: foreach key", key))
        for key, item in items:
            for ref in refs:
                if ref == "key":
                    continue  # checked above as a foreach key
                if ref == "item":
                    value = item
                elif ref.startswith("item."):
                    value = _lookup(item, ref[5:])
                else:
                    value = _lookup(params, ref)
                if value is not None:
                    out.append((f"{name}@{key}: ${{{ref}}}" if key else f"{name}: ${{{ref}}}", value))
    return out


def check_overlay(root: str | os.PathLike[str], base: Mapping[str, Any], merged: Mapping[str, Any], overlay: Path) -> None:
    """Refuse an overlay that turns ``trust_remote_code`` on or puts anything but plain names
    (:data:`PLAIN_NAME`) into a stage command; :func:`apply_params_overlay` skips this check
    only when its caller passes ``allow_unsafe``."""
    before = _remote_code_paths(base)
    turned_on = [p for p, v in _remote_code_paths(merged).items() if v not in (False, None) and before.get(p) != v]
    if turned_on:
        raise DagError(f"{overlay}: sets {', '.join(turned_on)} (a model folder's own code would run); "
                       "set it in params.yaml by hand, or pass allow_unsafe_overlay=true to the flow")
    dvc_file = Path(root) / "dvc.yaml"
    if not dvc_file.is_file():
        return
    try:
        dvc = yaml.safe_load(dvc_file.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as e:
        raise DagError(f"{dvc_file}: not YAML ({' '.join(str(e).split())})") from e
    for where, value in _command_values(dvc, merged):
        text = str(value)
        if isinstance(value, (Mapping, list)) or not PLAIN_NAME.match(text) or ".." in text:
            raise DagError(f"{overlay}: would put {text[:80]!r} into a stage command ({where}); a value there must be "
                           "a plain name (letters, digits, _ . -, no '..'), or pass allow_unsafe_overlay=true to the flow")


def apply_params_overlay(root: str | os.PathLike[str], overlay: str | os.PathLike[str],
                         allow_unsafe: bool = False) -> dict[str, Any]:
    """Merge the YAML file ``overlay`` into ``root/params.yaml`` (rewritten atomically); returns
    the merged params. The merged file is what DVC then tracks, so dvc.lock records the values
    a run really used. A relative ``overlay`` is taken from ``root``.

    The file is edited through a round-trip YAML parser: its comments, key order, flow styles
    and anchors stay, and only the values the overlay sets change. When the overlay changes the
    rows, the report stage's deps in ``root/dvc.yaml`` (every row's metrics files) are
    regenerated with them (:mod:`tasks._deps`).

    An overlay comes from whoever starts the flow run, so it may not turn ``trust_remote_code``
    on or put anything but plain names into a stage command (:func:`check_overlay`) unless
    ``allow_unsafe`` says so; the refusal is a :class:`DagError` and leaves params.yaml as it was."""
    root = Path(root)
    ov = Path(overlay) if Path(overlay).is_absolute() else root / overlay
    target = root / "params.yaml"
    if not ov.is_file():
        raise DagError(f"params overlay {ov} not found; give an existing YAML file or leave params_overlay empty")
    rt = round_trip_yaml()
    try:
        text = target.read_text(encoding="utf-8")
        base = yaml.safe_load(text) or {}
        extra = yaml.safe_load(ov.read_text(encoding="utf-8")) or {}
        tree = rt.load(text)
        extra_tree = rt.load(ov.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError, RoundTripError) as e:
        raise DagError(f"cannot read params for the overlay: {' '.join(str(e).split())}") from e
    if not isinstance(extra, Mapping) or not isinstance(base, Mapping):
        raise DagError(f"{ov} and {target} must each hold a YAML mapping of sections")
    # `replace_sections: [rows, ...]` in an overlay replaces those sections whole instead of
    # merging them: how a smaller profile drops ablation rows (a merge can only add or change).
    extra = dict(extra)
    replace = extra.pop("replace_sections", None) or []
    if not isinstance(replace, list) or any(k not in extra for k in replace):
        raise DagError(f"{ov}: replace_sections must list sections that the overlay itself gives")
    merged = {**merge_params(base, extra), **{k: extra[k] for k in replace}}
    if not allow_unsafe:
        check_overlay(root, base, merged, ov)
    if merged != base:
        if tree is None:
            tree = CommentedMap()
        _strip_comments(extra_tree)
        extra_tree.pop("replace_sections", None)
        _merge_tree(tree, extra_tree, set(replace), _shared_nodes(tree))
        buf = io.StringIO()
        rt.dump(tree, buf)
        out = _with_header(buf.getvalue(), f"# params.yaml with {ov.name} merged in by the Prefect flow (flows/dag.py)\n")
        if yaml.safe_load(out) != merged:  # the round trip must give exactly the merge's values
            raise DagError(f"merging {ov} into {target} would change values the overlay does not set "
                           "(a YAML construct the round trip cannot edit); merge that part by hand")
        atomic_write_text(target, out)  # never leave a half-written params file behind
        if (root / "dvc.yaml").is_file():
            write_deps(root, stages=REPORT_STAGES)
    return merged


# The round trip keeps what safe_dump would strip; these helpers edit its tree in place.


def _shared_nodes(tree: Any) -> set[int]:
    """ids of the mappings and lists that appear more than once (an anchor and its aliases)."""
    seen: set[int] = set()
    shared: set[int] = set()
    todo = [tree]
    while todo:
        node = todo.pop()
        if not isinstance(node, (CommentedMap, CommentedSeq)):
            continue
        if id(node) in seen:
            shared.add(id(node))
            continue
        seen.add(id(node))
        todo.extend(node.values() if isinstance(node, CommentedMap) else node)
    return shared


def _detach(node: Any) -> Any:
    """A copy of an aliased node, without its anchor: changing it leaves the other aliases alone."""
    copy = deepcopy(node)
    todo = [copy]
    while todo:
        n = todo.pop()
        if isinstance(n, (CommentedMap, CommentedSeq)):
            n.anchor.value = None
            todo.extend(n.values() if isinstance(n, CommentedMap) else n)
    return copy


def _strip_comments(node: Any) -> None:
    """Drop an overlay's own comments: they describe the overlay, not params.yaml."""
    if isinstance(node, (CommentedMap, CommentedSeq)):
        node.ca.items.clear()
        node.ca.comment = None
        node.ca.end = None
        for v in node.values() if isinstance(node, CommentedMap) else node:
            _strip_comments(v)


def _trailing_comment(node: Any) -> Any:
    """The comment token that follows a block mapping's last value (the next section's comment)."""
    while isinstance(node, CommentedMap) and len(node):
        last = next(reversed(node))
        item = node.ca.items.get(last)
        if item and len(item) > 2 and item[2] is not None:
            return item[2]
        node = node[last]
    return None


def _merge_tree(node: CommentedMap, overlay: Mapping[str, Any], replace: set[str], shared: set[int]) -> None:
    """merge_params on the round-trip tree: mappings merge key by key, anything else replaces."""
    for k, v in overlay.items():
        cur = node.get(k)
        if k not in replace and isinstance(v, Mapping) and isinstance(cur, Mapping):
            if id(cur) in shared:
                cur = _detach(cur)
                node[k] = cur
            last = next(reversed(cur), None)
            _merge_tree(cur, v, set(), shared)
            # Keys the overlay adds go after the old last one: so must the comment that followed it.
            item = cur.ca.items.get(last) if last is not None else None
            if item and len(item) > 2 and item[2] is not None and next(reversed(cur)) != last and not cur.fa.flow_style():
                cur.ca.items.setdefault(next(reversed(cur)), [None, None, None, None])[2] = item[2]
                item[2] = None
            continue
        tail = _trailing_comment(cur)
        node[k] = v
        if tail is not None:
            # The comment after the old value introduces whatever follows it; keep it there.
            if isinstance(v, CommentedMap) and len(v) and not v.fa.flow_style():
                v.ca.items.setdefault(next(reversed(v)), [None, None, None, None])[2] = tail
            else:
                node.ca.items.setdefault(k, [None, None, None, None])[2] = tail


def _with_header(text: str, header: str) -> str:
    """``text`` with ``header`` as its first line, replacing an earlier merge's header."""
    lines = text.splitlines(keepends=True)
    while lines and lines[0].startswith("# params.yaml with ") and "merged in by the Prefect flow" in lines[0]:
        lines.pop(0)
    return header + "".join(lines)
