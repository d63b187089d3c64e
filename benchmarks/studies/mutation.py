"""Mutation testing of the core modules: do the tests notice a small realistic bug?

``python -m benchmarks.studies.mutation`` samples a fixed, seeded set of mutation sites in the
core modules (:data:`TARGETS`), applies each mutant to a temporary copy of the tree (the
worktree's files are never touched), runs the test files mapped to the mutated module with
``-x -q`` and a per-mutant timeout, and writes ``results/mutation/mutants.json`` and the
self-contained page ``results/mutation/summary.md`` (score, per-module kills and survivors,
every survivor with ``file:line``, the change and its verdict).

Commands::

    # the run: sample, apply, test; 1 worker, under ``nice``
    python -m benchmarks.studies.mutation --count 200 --seed 0
    # the same sites with some test files left out (the score of the suite before them)
    python -m benchmarks.studies.mutation --count 200 --seed 0 --without tests/test_pinned_values.py
    # run the recorded survivors again with the current tests (after adding tests)
    python -m benchmarks.studies.mutation --rerun-survivors
    # rebuild summary.md from mutants.json and the verdicts file, no test run
    python -m benchmarks.studies.mutation --summary-only
    # print the sampled mutants, no test run
    python -m benchmarks.studies.mutation --list

Operators (:data:`OPERATORS`): arithmetic operator swaps (``+ -``, ``* /``, ``** -> *``, also in
augmented assignments), comparison flips (``< <=``, ``> >=``, ``== !=``, ``is``/``is not``,
``in``/``not in``), constant changes (``x2``, ``/2``, ``+1``; ``0 -> 1``), sign flips (a unary
minus removed), boolean negation (``not`` removed, ``and <-> or``, ``True <-> False``, an
``if``/``while``/conditional-expression test negated) and return-value replacements (a boolean
result negated, any other result replaced by ``None``). Not mutated: docstrings, string
constants, f-strings, annotations, ``raise`` and ``assert`` statements (their messages),
``warnings.warn`` calls, decorators, ``__all__``.

Why an own operator set rather than mutmut or cosmic-ray:

- numba: the plant, the geometry, the table step and the planner's cost are
  ``@compiled`` (``numba.njit(cache=True)``) kernels. mutmut 3 rewrites every function into a
  trampoline that dispatches on an environment variable, which numba cannot compile, and
  both tools leave numba's on-disk cache keyed on a file stamp they do not manage. Here a
  mutant in a kernel file gets that file's numba cache removed before its run (the kernel is
  compiled from the mutated source) and restored after it (the next mutant of another file
  reuses the compiled original); kernels in other files are not affected (no kernel calls a
  kernel of another file).
- speed on a shared 2-core machine: one worker process imports the third-party libraries
  (numpy, scipy, gymnasium, highway-env, numba, cvxpy, pytest) once and forks a child per
  mutant, which imports the project from the mutated copy and runs pytest in-process.
  mutmut 2 and cosmic-ray start a fresh interpreter (and pay those imports) per mutant.
- targeted test selection: each module runs only its mapped test files (:data:`TARGETS`),
  never the frozen reference trajectory ``tests/test_env_trajectory.py`` (it proves that
  something changed, not what is right: its kills do not count), so a mutant's verdict says
  which test of *what is right* noticed it.
- a bounded, reproducible sample: a seeded sample of sites per module (``--count``,
  ``--seed``), not every mutant of a 10 000-line tree.

Verdicts: ``killed`` (a mapped test failed or errored), ``timeout`` (the run exceeded its
budget: counted as killed, a mutant that hangs the suite is noticed), ``survived``. The score
is ``killed / (mutants - equivalent)``; equivalent mutants are argued one by one in the
verdicts file ``results/mutation/verdicts.json`` (``{"<mutant id>": {"verdict":
"equivalent" | "killed-by-new-test", "note": "..."}}``), which the summary reads.

Offline tables: the runs use a warm table cache copied from ``$RMPC_CACHE_DIR`` (or
``~/.cache/rmpc-env``). A cached table is found by a key that hashes every design parameter, so a
mutant that changes a design builds its table with the mutated code; a mutant of the build
itself is run by the tests that build their tables directly (``tests/test_offline.py``), and a
table loaded from the cache is certified by the (mutated) certificate code at load. A mutant of
:data:`TABLE_MODULES` gets a private copy of the cache.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import dataclasses
import json
import math
import os
import random
import resource
import shlex
import shutil
import signal
import sys
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "OPERATORS",
    "REPO",
    "SCOPES",
    "TARGETS",
    "Mutant",
    "apply_mutant",
    "enumerate_sites",
    "main",
    "sample_mutants",
    "score",
]

REPO = Path(__file__).resolve().parents[2]
"""The tree the mutants are drawn from (the checkout this file is in)."""

DEFAULT_OUT = REPO / "results" / "mutation"

FROZEN_TRAJECTORY_TEST = "tests/test_env_trajectory.py"
"""The frozen reference trajectory: never run for the score (see the module docstring)."""

_PINNED = "tests/test_pinned_values.py"
"""Values fixed by the paper, the physics and the documented defaults, by hand: first for every module."""

_TRACKER_TESTS = " or ".join(
    (
        "paper_psi_dot_ref", "positive_definite_weight", "offset_steady_state", "lqr_matches", "bad_options",
        "weight_grows", "directions_file", "make_the_design_infeasible",
    )
)  # fmt: skip
"""The tests of ``tests/test_trackers.py`` that build no table in a fresh cache (the others build every
table from scratch, minutes each); the trackers' closed loops run in ``tests/test_policies.py``."""

TARGETS: dict[str, tuple[str, ...]] = {
    "rmpc_env/env.py": (_PINNED, "tests/test_action.py", "tests/test_env.py"),
    "rmpc_env/plant.py": (_PINNED, "tests/test_plant.py", "tests/test_plant_compiled.py"),
    "rmpc_env/traffic.py": (_PINNED, "tests/test_clearance.py", "tests/test_env.py"),
    "rmpc_env/geometry.py": (_PINNED, "tests/test_geometry.py", "tests/test_clearance.py"),
    "controllers/rmpc/certificate.py": (_PINNED, "tests/test_offline.py", "tests/test_lmi.py"),
    "controllers/rmpc/offline.py": (_PINNED, "tests/test_offline.py"),
    "controllers/rmpc/trackers.py": (_PINNED, f"tests/test_trackers.py -k '{_TRACKER_TESTS}'", "tests/test_policies.py"),
    "controllers/planning/potentials.py": (_PINNED, "tests/test_planner.py"),
    "controllers/planning/trajectory.py": (_PINNED, "tests/test_trajectory.py", "tests/test_planner.py"),
    "controllers/planning/apf.py": (_PINNED, "tests/test_planner.py"),
    "controllers/planning/_kernels.py": (_PINNED, "tests/test_planner.py"),
    "controllers/hierarchical.py": (_PINNED, "tests/test_policies.py"),
    "benchmarks/metrics.py": (_PINNED, "tests/test_metrics.py"),
}
"""Core module -> the test files run for its mutants, in order, one pytest run per entry (an entry may
carry pytest options, e.g. ``-k``); the first failure ends a mutant's run, so the fastest, most
specific files come first. ``tests/test_certificate.py`` (the shipped designs, minutes) is not
mapped: the certificate's conditions are tested in ``tests/test_offline.py`` and ``tests/test_lmi.py``."""

SCOPES: dict[str, tuple[str, ...]] = {
    "rmpc_env/env.py": (
        "step", "physical_observation", "steering_limits", "lane_centres", "road_edges", "target_lane_y", "_reset",
        "_simulate", "_actuator_info", "_update_warning", "_update_completion", "_rewards", "_reward", "_offroad",
        "_is_success", "_is_terminated", "_is_truncated", "_info", "control_settings",
    ),
    "rmpc_env/traffic.py": ("planar_velocity", "footprint", "clearly_separated", "clearance", "kind_of", "velocity_xy"),
}  # fmt: skip
"""Modules mutated only inside these functions: the env's rules (step, actuator flags, warning,
completion, rewards, episode end, info), not its construction and rendering; the traffic
module's geometry (footprints, separation, clearance), not highway-env's IDM glue."""

MODULE_WEIGHTS: dict[str, float] = {
    "rmpc_env/env.py": 1.3,
    "rmpc_env/plant.py": 1.0,
    "rmpc_env/traffic.py": 0.8,
    "rmpc_env/geometry.py": 0.8,
    "controllers/rmpc/certificate.py": 0.8,
    "controllers/rmpc/offline.py": 1.0,
    "controllers/rmpc/trackers.py": 1.0,
    "controllers/planning/potentials.py": 1.0,
    "controllers/planning/trajectory.py": 0.6,
    "controllers/planning/apf.py": 1.0,
    "controllers/planning/_kernels.py": 0.6,
    "controllers/hierarchical.py": 1.0,
    "benchmarks/metrics.py": 1.0,
}
"""Relative share of the sample per module (times the square root of its number of sites)."""

TABLE_MODULES = frozenset({"controllers/rmpc/offline.py", "controllers/rmpc/certificate.py", "controllers/rmpc/trackers.py"})
"""Modules whose mutants get a private copy of the warm table cache (a mutant that writes a table
cannot leave it to the next mutant)."""

UNMUTATED_NAMES = frozenset({"CACHE_FORMAT_VERSION"})
"""Module constants not mutated: a new cache format version only invalidates the table caches."""

TIMEOUT_FACTOR = 3.0
"""A mutant's run may take this many times the CPU time of the unmutated run of its tests (plus
:data:`TIMEOUT_SLACK_S`, which also covers compiling a mutated numba kernel). The budget is CPU time
(``RLIMIT_CPU`` of the child), not wall time: on a shared machine the wall time of a run depends on
the other jobs. A wall-clock limit of :data:`WALL_FACTOR` times the CPU budget catches a run that sleeps."""
TIMEOUT_SLACK_S = 60.0
DEFAULT_CPU_S = 40.0
"""The unmutated CPU time assumed for a module with ``--no-baseline`` (above every mapped set's)."""
WALL_FACTOR = 20.0

THIRD_PARTY = ("numpy", "scipy", "scipy.linalg", "scipy.signal", "gymnasium", "highway_env", "numba", "cvxpy", "pytest")
"""Imported once by the worker before it forks a child per mutant."""

PROJECT_PACKAGES = ("rmpc_env", "controllers", "benchmarks", "tests")

OPERATORS = ("arithmetic", "comparison", "constant", "sign", "boolean", "return")

_ARITH = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.Pow: ast.Mult, ast.FloorDiv: ast.Div}
_CMP = {
    ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq,
    ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In,
}  # fmt: skip


@dataclasses.dataclass
class Mutant:
    """One mutation of one site.

    :ivar id: ``<module>:<line>:<col>:<operator>:<variant>``, stable while the module's source is
    :ivar module: path of the mutated file, relative to the repository
    :ivar line: 1-based line of the site in the original source
    :ivar operator: one of :data:`OPERATORS`
    :ivar before: the original expression (``ast.unparse``)
    :ivar after: the mutated expression
    :ivar status: ``"pending"``, ``"killed"``, ``"timeout"``, ``"survived"``
    :ivar killed_by: the first failing test (pytest node id), if any
    :ivar duration_s: wall time of the mutant's run (s)
    :ivar rerun_status: the status when the survivors were run again with the current tests
    :ivar rerun_killed_by: the first failing test of that run
    """

    id: str
    module: str
    line: int
    col: int
    end_line: int
    end_col: int
    operator: str
    variant: str
    before: str
    after: str
    status: str = "pending"
    killed_by: str = ""
    duration_s: float = 0.0
    rerun_status: str = ""
    rerun_killed_by: str = ""


# --------------------------------------------------------------------------- sites


def _is_docstring(node: ast.AST, parent: ast.AST | None) -> bool:
    return (
        isinstance(node, ast.Expr)
        and isinstance(node.value, ast.Constant)
        and isinstance(node.value.value, str)
        and parent is not None
    )


class _SiteFinder(ast.NodeVisitor):
    """Collects ``(node, operator, variant, replacement)`` for every mutable site of a module."""

    def __init__(self, scope: tuple[str, ...] | None = None) -> None:
        self.sites: list[tuple[ast.AST, str, str, ast.AST]] = []
        self.scope = scope
        self._functions: list[str] = []

    # ---- contexts that are not mutated
    def visit_Raise(self, node: ast.Raise) -> None:
        return

    def visit_Assert(self, node: ast.Assert) -> None:
        return

    def visit_JoinedStr(self, node: ast.JoinedStr) -> None:
        return

    def visit_arg(self, node: ast.arg) -> None:
        return  # annotations

    def visit_Call(self, node: ast.Call) -> None:
        func = node.func
        name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
        if name in ("warn", "print", "TypeVar", "cast"):
            return
        self.visit(node.func)
        for a in node.args:
            self.visit(a)
        for k in node.keywords:
            if k.arg != "stacklevel":
                self.visit(k.value)

    def _visit_function(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        self._functions.append(node.name)
        try:
            self._visit_function_body(node)
        finally:
            self._functions.pop()

    def _visit_function_body(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        for default in [*node.args.defaults, *(d for d in node.args.kw_defaults if d is not None)]:
            self.visit(default)
        body = node.body
        if body and _is_docstring(body[0], node):
            body = body[1:]
        for stmt in body:
            self.visit(stmt)

    visit_FunctionDef = _visit_function
    visit_AsyncFunctionDef = _visit_function

    def visit_ClassDef(self, node: ast.ClassDef) -> None:
        body = node.body
        if body and _is_docstring(body[0], node):
            body = body[1:]
        for stmt in body:
            if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str):
                continue  # attribute docstrings
            self.visit(stmt)

    def visit_Module(self, node: ast.Module) -> None:
        for stmt in node.body:
            if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str):
                continue
            if isinstance(stmt, (ast.Import, ast.ImportFrom)):
                continue
            if isinstance(stmt, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in stmt.targets):
                continue
            if isinstance(stmt, ast.If) and isinstance(stmt.test, ast.Name) and stmt.test.id == "TYPE_CHECKING":
                continue
            self.visit(stmt)

    def visit_AnnAssign(self, node: ast.AnnAssign) -> None:
        if isinstance(node.target, ast.Name) and node.target.id in UNMUTATED_NAMES:
            return
        if node.value is not None:
            self.visit(node.value)

    # ---- operators
    def _add(self, node: ast.AST, operator: str, variant: str, replacement: ast.AST) -> None:
        if self.scope is not None and not (set(self._functions) & set(self.scope)):
            return
        self.sites.append((node, operator, variant, replacement))

    def visit_BinOp(self, node: ast.BinOp) -> None:
        strings = any(isinstance(s, (ast.JoinedStr,)) or (isinstance(s, ast.Constant) and isinstance(s.value, str))
                      for s in (node.left, node.right))  # fmt: skip
        new_op = _ARITH.get(type(node.op))
        if new_op is not None and not strings:
            self._add(node, "arithmetic", f"{type(node.op).__name__}->{new_op.__name__}",
                      ast.BinOp(left=node.left, op=new_op(), right=node.right))  # fmt: skip
        self.generic_visit(node)

    def visit_AugAssign(self, node: ast.AugAssign) -> None:
        new_op = _ARITH.get(type(node.op))
        if new_op is not None:
            self._add(node, "arithmetic", f"{type(node.op).__name__}=->{new_op.__name__}=",
                      ast.AugAssign(target=node.target, op=new_op(), value=node.value))  # fmt: skip
        self.visit(node.value)

    def visit_Compare(self, node: ast.Compare) -> None:
        for i, op in enumerate(node.ops):
            new_op = _CMP.get(type(op))
            if new_op is None:
                continue
            ops = list(node.ops)
            ops[i] = new_op()
            self._add(node, "comparison", f"{i}:{type(op).__name__}->{new_op.__name__}",
                      ast.Compare(left=node.left, ops=ops, comparators=node.comparators))  # fmt: skip
        self.generic_visit(node)

    def visit_Constant(self, node: ast.Constant) -> None:
        value = node.value
        if isinstance(value, bool):
            self._add(node, "boolean", "flip", ast.Constant(not value))
            return
        if not isinstance(value, (int, float)) or isinstance(value, complex):
            return
        if value == 0:
            self._add(node, "constant", "0->1", ast.Constant(type(value)(1)))
            return
        variants: dict[str, float]
        if isinstance(value, int):
            variants = {"x2": value * 2, "+1": value + 1}
        else:
            variants = {"x2": value * 2.0, "/2": value / 2.0, "+1": value + 1.0}
        for name, new in variants.items():
            self._add(node, "constant", name, ast.Constant(new))

    def visit_UnaryOp(self, node: ast.UnaryOp) -> None:
        if isinstance(node.op, ast.USub):
            self._add(node, "sign", "-x->x", node.operand)
            if isinstance(node.operand, ast.Constant):
                return
        elif isinstance(node.op, ast.Not):
            self._add(node, "boolean", "not x->x", node.operand)
        self.visit(node.operand)

    def visit_BoolOp(self, node: ast.BoolOp) -> None:
        new_op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
        self._add(node, "boolean", f"{type(node.op).__name__}->{type(new_op).__name__}",
                  ast.BoolOp(op=new_op, values=node.values))  # fmt: skip
        self.generic_visit(node)

    def _negate_test(self, test: ast.expr) -> None:
        self._add(test, "boolean", "negate-test", ast.UnaryOp(op=ast.Not(), operand=test))

    def visit_If(self, node: ast.If) -> None:
        self._negate_test(node.test)
        self.generic_visit(node)

    def visit_While(self, node: ast.While) -> None:
        self._negate_test(node.test)
        self.generic_visit(node)

    def visit_IfExp(self, node: ast.IfExp) -> None:
        self._negate_test(node.test)
        self.generic_visit(node)

    def visit_Return(self, node: ast.Return) -> None:
        value = node.value
        if value is None or (isinstance(value, ast.Constant) and value.value is None):
            return
        boolean = isinstance(value, (ast.Compare, ast.BoolOp)) or (
            isinstance(value, ast.UnaryOp) and isinstance(value.op, ast.Not)
        )
        boolean = boolean or (isinstance(value, ast.Call) and isinstance(value.func, ast.Name) and value.func.id == "bool")
        if boolean:
            self._add(value, "return", "negate", ast.UnaryOp(op=ast.Not(), operand=value))
        else:
            self._add(value, "return", "None", ast.Constant(None))
        self.visit(value)


def _relative(module: str | Path) -> str:
    return Path(module).as_posix()


def enumerate_sites(module: str, source: str) -> list[Mutant]:
    """Every mutant of every mutable site of ``source`` (the text of ``module``), in source order."""
    tree = ast.parse(source)
    finder = _SiteFinder(SCOPES.get(_relative(module)))
    finder.visit(tree)
    lines = source.splitlines(keepends=True)
    mutants = []
    for node, operator, variant, replacement in finder.sites:
        line, col = node.lineno, node.col_offset  # type: ignore[attr-defined]
        end_line, end_col = node.end_lineno, node.end_col_offset  # type: ignore[attr-defined]
        before = _segment(lines, line, col, end_line or line, end_col or col) or ast.unparse(node)
        after = ast.unparse(replacement)
        mutants.append(
            Mutant(
                id=f"{_relative(module)}:{line}:{col}:{operator}:{variant}",
                module=_relative(module),
                line=line,
                col=col,
                end_line=end_line or line,
                end_col=end_col or col,
                operator=operator,
                variant=variant,
                before=" ".join(before.split()),
                after=after,
            )
        )
    return mutants


def _segment(lines: list[str], line: int, col: int, end_line: int, end_col: int) -> str:
    """The source text from (line, col) to (end_line, end_col) (1-based lines, UTF-8 byte columns)."""
    if line == end_line:
        return lines[line - 1].encode()[col:end_col].decode()
    parts = [
        lines[line - 1].encode()[col:].decode(),
        *lines[line : end_line - 1],
        lines[end_line - 1].encode()[:end_col].decode(),
    ]
    return "".join(parts)


def _offset(lines: list[str], line: int, col: int) -> int:
    """Character offset of (1-based line, UTF-8 byte column) in the joined ``lines``."""
    prefix = sum(len(s) for s in lines[: line - 1])
    return prefix + len(lines[line - 1].encode()[:col].decode())


def apply_mutant(source: str, mutant: Mutant) -> str:
    """``source`` with the mutant's site replaced by its mutated text (parenthesized when an expression).

    :raises SyntaxError: the mutated source does not compile
    """
    lines = source.splitlines(keepends=True)
    start = _offset(lines, mutant.line, mutant.col)
    end = _offset(lines, mutant.end_line, mutant.end_col)
    statement = mutant.operator == "arithmetic" and mutant.variant.endswith("=")
    text = mutant.after if statement else f"({mutant.after})"
    mutated = source[:start] + text + source[end:]
    compile(mutated, mutant.module, "exec")
    return mutated


def sample_mutants(repo: Path, count: int, seed: int, modules: Sequence[str] | None = None) -> list[Mutant]:
    """A seeded sample of ``count`` mutants over the target modules.

    Each module gets ``count * w * sqrt(sites) / sum(...)`` mutants (``w`` from :data:`MODULE_WEIGHTS`,
    at least 3), drawn without replacement; the result is sorted by module and line.
    """
    modules = list(modules or TARGETS)
    sources = {module: (repo / module).read_text() for module in modules}
    per_module = {module: enumerate_sites(module, sources[module]) for module in modules}
    weights = {m: MODULE_WEIGHTS.get(m, 1.0) * len(per_module[m]) ** 0.5 for m in modules}
    total = sum(weights.values())
    quota = {m: max(3, round(count * w / total)) for m, w in weights.items()}
    if len(modules) == 1:
        quota = {modules[0]: count}
    # fix the rounding so the quotas add up to count (largest modules absorb the difference)
    order = sorted(modules, key=lambda m: -weights[m])
    i = 0
    while sum(quota.values()) != count and count >= 3 * len(modules):
        m = order[i % len(order)]
        step = 1 if sum(quota.values()) < count else -1
        if quota[m] + step >= 3:
            quota[m] += step
        i += 1
    rng = random.Random(seed)
    chosen: list[Mutant] = []
    for module in modules:
        sites = per_module[module]
        taken = 0
        for site in rng.sample(sites, len(sites)):  # a seeded order; a site whose mutant does not compile is skipped
            if taken == quota[module]:
                break
            try:
                apply_mutant(sources[module], site)
            except SyntaxError:
                continue
            chosen.append(site)
            taken += 1
    return sorted(chosen, key=lambda m: (m.module, m.line, m.col, m.operator, m.variant))


# --------------------------------------------------------------------------- running


@dataclasses.dataclass
class RunResult:
    status: str  # "killed", "timeout", "survived"
    killed_by: str
    duration_s: float
    returncode: int
    cpu_s: float


def _numba_cache_files(copy: Path, module: str) -> list[Path]:
    path = copy / module
    stem = path.stem
    cache = path.parent / "__pycache__"
    return [p for p in cache.glob(f"{stem}.*") if p.suffix in (".nbi", ".nbc")] if cache.is_dir() else []


def _pyc_files(copy: Path, module: str) -> list[Path]:
    path = copy / module
    cache = path.parent / "__pycache__"
    return list(cache.glob(f"{path.stem}.*.pyc")) if cache.is_dir() else []


def _first_failure(log: str) -> str:
    for line in log.splitlines():
        for prefix in ("FAILED ", "ERROR "):
            if line.startswith(prefix):
                return line[len(prefix) :].split(" - ")[0].strip()
    return ""


def _child(copy: Path, tests: Sequence[str], log_path: Path, cache_dir: Path, cpu_limit_s: float) -> None:
    """In a forked child: import the project from ``copy`` and run pytest on ``tests``; never returns."""
    code = 3
    try:
        os.setpgid(0, 0)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        limit = math.ceil(cpu_limit_s)
        resource.setrlimit(resource.RLIMIT_CPU, (limit, limit + 10))
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
        sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
        os.chdir(copy)
        for name in list(sys.modules):
            if name.split(".")[0] in PROJECT_PACKAGES:
                del sys.modules[name]
        sys.path[:] = [str(copy)] + [p for p in sys.path if p not in ("", str(REPO)) and Path(p).resolve() != REPO]
        sys.dont_write_bytecode = True
        os.environ["RMPC_CACHE_DIR"] = str(cache_dir)
        os.environ["PYTHONDONTWRITEBYTECODE"] = "1"
        import pytest

        # one file after the other: a mutant killed by the first file pays only that file's imports
        for test in tests:
            code = int(pytest.main(["-x", "-q", "-p", "no:cacheprovider", "-rfE", *shlex.split(test)]))
            if code != 0:
                break
    except BaseException as exc:  # the child must exit, whatever happened
        with contextlib.suppress(Exception):
            print(f"mutation worker child failed: {exc!r}", flush=True)
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def run_tests(copy: Path, tests: Sequence[str], cache_dir: Path, cpu_limit_s: float, log_path: Path) -> RunResult:
    """Fork a child that runs ``tests`` in ``copy`` with ``cpu_limit_s`` of CPU time (and
    :data:`WALL_FACTOR` times that of wall time, then its process group is killed)."""
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        _child(copy, tests, log_path, cache_dir, cpu_limit_s)
    status = 0
    cpu_s = 0.0
    try:
        while True:
            done, status, usage = os.wait4(pid, os.WNOHANG)
            if done:
                cpu_s = usage.ru_utime + usage.ru_stime
                break
            if time.monotonic() - t0 > WALL_FACTOR * cpu_limit_s:
                os.killpg(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return RunResult("timeout", "(wall-clock limit)", time.monotonic() - t0, -9, float("nan"))
            time.sleep(0.1)
    except BaseException:  # interrupted: leave no child behind
        with contextlib.suppress(ProcessLookupError, ChildProcessError):
            os.killpg(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        raise
    duration = time.monotonic() - t0
    code = os.waitstatus_to_exitcode(status)
    if code in (-signal.SIGXCPU, -signal.SIGKILL):
        return RunResult("timeout", "(CPU-time limit)", duration, code, cpu_s)
    log = log_path.read_text(errors="replace") if log_path.exists() else ""
    if code == 0:
        return RunResult("survived", "", duration, code, cpu_s)
    if code in (1, 2):  # tests failed / errored (collection included)
        return RunResult("killed", _first_failure(log) or "(collection error)", duration, code, cpu_s)
    if code == 5:  # no tests collected: a broken selection, not a kill
        raise RuntimeError(f"no tests collected for {tests}; see {log_path}")
    return RunResult("killed", f"(pytest exit code {code})", duration, code, cpu_s)


def _warm_imports() -> None:
    """Import the third-party libraries once, before forking (single-threaded BLAS: 1 worker)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import importlib

    for name in THIRD_PARTY:
        with contextlib.suppress(ImportError):
            importlib.import_module(name)


def _copy_tree(repo: Path, dest: Path) -> None:
    for name in ("rmpc_env", "controllers", "benchmarks", "tests"):
        shutil.copytree(repo / name, dest / name, ignore=shutil.ignore_patterns("*.pyc"), copy_function=shutil.copy2)
    for name in ("pyproject.toml", "README.md"):
        if (repo / name).exists():
            shutil.copy2(repo / name, dest / name)


def _tests_for(module: str, without: Sequence[str]) -> list[str]:
    skip = {FROZEN_TRAJECTORY_TEST, *without}
    return [t for t in TARGETS[module] if t not in skip]


@contextlib.contextmanager
def _mutated(copy: Path, mutant: Mutant, original: str) -> Iterator[None]:
    """Write the mutant into the copy (its numba and bytecode caches set aside); restore everything after."""
    path = copy / mutant.module
    stat = path.stat()
    backup = Path(tempfile.mkdtemp(prefix="numba-", dir=copy.parent))
    saved = []
    for f in _numba_cache_files(copy, mutant.module):
        shutil.move(str(f), backup / f.name)
        saved.append(f)
    for f in _pyc_files(copy, mutant.module):
        f.unlink()
    try:
        path.write_text(apply_mutant(original, mutant))
        yield
    finally:
        path.write_text(original)
        os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
        for f in _numba_cache_files(copy, mutant.module):
            f.unlink()
        for f in saved:
            shutil.move(str(backup / f.name), f)
        shutil.rmtree(backup, ignore_errors=True)


def _check_imports_from(copy: Path, log_dir: Path) -> None:
    """Fail unless a forked child imports the project from the copy (not the editable install)."""
    probe = copy / "tests" / "test_mutation_probe_tmp.py"
    probe.write_text(
        "import benchmarks.metrics, controllers, rmpc_env\n"
        "from pathlib import Path\n"
        f"ROOT = Path({str(copy)!r})\n"
        "def test_imports_come_from_the_copy():\n"
        "    for m in (benchmarks.metrics, controllers, rmpc_env):\n"
        "        assert Path(m.__file__).resolve().is_relative_to(ROOT), m.__file__\n"
    )
    try:
        result = run_tests(copy, [str(probe.relative_to(copy))], copy / "tables", 120.0, log_dir / "probe.log")
    finally:
        probe.unlink()
    if result.status != "survived":
        raise RuntimeError(f"the mutation worker does not import the project from its copy; see {log_dir / 'probe.log'}")


def run_mutants(
    mutants: list[Mutant],
    *,
    repo: Path = REPO,
    without: Sequence[str] = (),
    rerun: bool = False,
    timeout_factor: float = TIMEOUT_FACTOR,
    progress: bool = True,
    baseline_cpu_s: dict[str, float] | None = None,
    check_tests: Sequence[str] = (),
    order_seed: int | None = None,
    after_each: Callable[[], None] | None = None,
) -> dict[str, float]:
    """Run every mutant of ``mutants`` (in place: ``status``/``killed_by``, or the ``rerun_*`` fields).

    :param baseline_cpu_s: CPU times of the unmutated runs per module (recorded by a run before this one): given, the
        modules' tests are not run unmutated first, only ``check_tests`` (which must pass)
    :param check_tests: test files run once unmutated before the mutants when ``baseline_cpu_s`` is given
    :param order_seed: run the mutants in this seeded random order (a run stopped early then covers
        every module), default: as given
    :param after_each: called after every mutant (e.g. to write the results so far)
    :return: the CPU time (s) of the unmutated run of each module's tests
    """
    _warm_imports()
    with tempfile.TemporaryDirectory(prefix="rmpc-mutation-") as tmp:
        root = Path(tmp)
        copy = root / "tree"
        _copy_tree(repo, copy)
        logs = root / "logs"
        logs.mkdir()
        warm_tables = root / "tables"
        source_cache = Path(os.environ.get("RMPC_CACHE_DIR", Path.home() / ".cache" / "rmpc-env")).expanduser()
        if source_cache.is_dir():
            shutil.copytree(source_cache, warm_tables, dirs_exist_ok=True)
        warm_tables.mkdir(exist_ok=True)
        _check_imports_from(copy, logs)
        modules = sorted({m.module for m in mutants}, key=list(TARGETS).index)
        baseline: dict[str, float] = dict(baseline_cpu_s or {})
        checks = [(f"check {t}", [t]) for t in check_tests] if baseline_cpu_s is not None else []
        for module in modules if baseline_cpu_s is None else []:
            checks.append((module, _tests_for(module, without)))
        for module, tests in checks:
            result = run_tests(copy, tests, warm_tables, 1800.0, logs / "baseline.log")
            if result.status != "survived":
                raise RuntimeError(
                    f"the unmutated tests of {module} fail ({result.killed_by}); fix them first: "
                    + (logs / "baseline.log").read_text(errors="replace")[-3000:]
                )
            if not module.startswith("check "):
                baseline[module] = result.cpu_s
            if progress:
                print(
                    f"baseline {module}: {result.duration_s:.1f} s, cpu {result.cpu_s:.1f} s ({' '.join(tests)})", flush=True
                )
        originals = {module: (copy / module).read_text() for module in modules}
        order = list(mutants)
        if order_seed is not None:
            random.Random(order_seed).shuffle(order)
        for i, mutant in enumerate(order):
            tests = _tests_for(mutant.module, without)
            cpu_limit = timeout_factor * baseline.get(mutant.module, DEFAULT_CPU_S) + TIMEOUT_SLACK_S
            cache = warm_tables
            if mutant.module in TABLE_MODULES:
                cache = Path(tempfile.mkdtemp(prefix="tables-", dir=root))
                shutil.copytree(warm_tables, cache, dirs_exist_ok=True)
            with _mutated(copy, mutant, originals[mutant.module]):
                result = run_tests(copy, tests, cache, cpu_limit, logs / "mutant.log")
            if cache != warm_tables:
                shutil.rmtree(cache, ignore_errors=True)
            if rerun:
                mutant.rerun_status, mutant.rerun_killed_by = result.status, result.killed_by
            else:
                mutant.status, mutant.killed_by, mutant.duration_s = result.status, result.killed_by, result.duration_s
            if progress:
                print(
                    f"[{i + 1}/{len(mutants)}] {result.status:8s} {result.duration_s:6.1f} s "
                    f"(cpu {result.cpu_s:5.1f} s)  {mutant.id}  "
                    f"{mutant.before!r} -> {mutant.after!r}  {result.killed_by}",
                    flush=True,
                )
            if after_each is not None:
                after_each()
    return baseline


# --------------------------------------------------------------------------- results


def _final_status(mutant: Mutant, after: bool) -> str:
    if after and mutant.status == "survived" and mutant.rerun_status:
        return mutant.rerun_status
    return mutant.status


def score(mutants: Sequence[Mutant], verdicts: dict[str, dict[str, str]], after: bool) -> dict[str, Any]:
    """Kills, survivors and the score ``killed / (mutants - equivalent)``.

    :param after: count the survivors killed when run again (``rerun_status``) as killed
    """
    mutants = [m for m in mutants if m.status != "pending"]  # not run (a run stopped early)
    final = {m.id: _final_status(m, after) for m in mutants}
    equivalent = {m.id for m in mutants if final[m.id] == "survived" and verdicts.get(m.id, {}).get("verdict") == "equivalent"}
    killed = sum(final[m.id] in ("killed", "timeout") for m in mutants)
    considered = len(mutants) - len(equivalent)
    return {
        "mutants": len(mutants),
        "killed": killed,
        "timeouts": sum(final[m.id] == "timeout" for m in mutants),
        "equivalent": len(equivalent),
        "survived": considered - killed,
        "score": killed / considered if considered else float("nan"),
    }


def _load(out: Path) -> tuple[dict[str, Any], list[Mutant]]:
    data = json.loads((out / "mutants.json").read_text())
    return data, [Mutant(**m) for m in data["mutants"]]


def _load_verdicts(out: Path) -> dict[str, dict[str, str]]:
    path = out / "verdicts.json"
    return json.loads(path.read_text()) if path.exists() else {}


def write_results(out: Path, meta: dict[str, Any], mutants: Sequence[Mutant]) -> None:
    """Write ``mutants.json`` and ``summary.md`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    data = {**meta, "mutants": [dataclasses.asdict(m) for m in mutants]}
    (out / "mutants.json").write_text(json.dumps(data, indent=1) + "\n")
    (out / "summary.md").write_text(summary_markdown(meta, mutants, _load_verdicts(out)))


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def summary_markdown(meta: dict[str, Any], mutants: Sequence[Mutant], verdicts: dict[str, dict[str, str]]) -> str:
    """The page ``results/mutation/summary.md``."""
    before = score(mutants, verdicts, after=False)
    after = score(mutants, verdicts, after=True)
    lines = [
        "# Mutation testing of the core modules",
        "",
        "Generated by `benchmarks/studies/mutation.py` from `results/mutation/mutants.json` and the argued",
        "verdicts in `results/mutation/verdicts.json`; do not edit by hand. Regenerate:",
        "",
        "```bash",
        *meta.get("commands", []),
        "python -m benchmarks.studies.mutation --summary-only  # this page, from the two files, without a run",
        "```",
        "",
        f"{before['mutants']} mutants run"
        + (
            f" of {len(mutants)} sampled (the run was stopped early; the rest are listed as not run)"
            if before["mutants"] < len(mutants)
            else ""
        )
        + f" (seed {meta.get('seed')}, in a seeded random order), sampled from the sites of "
        f"{len({m.module for m in mutants})} core modules; each applied to a temporary copy of the tree and "
        "tested with the module's mapped test files (`-x -q`, a per-mutant CPU-time limit of "
        + (
            f"{meta.get('timeout_factor', TIMEOUT_FACTOR):g} x the unmutated run's + {TIMEOUT_SLACK_S:g} s). "
            if meta.get("baseline_cpu_s")
            else f"{meta.get('timeout_factor', TIMEOUT_FACTOR) * DEFAULT_CPU_S + TIMEOUT_SLACK_S:g} s: `--no-baseline`, "
            "the mapped tests were not run unmutated first; they pass on the tree the mutants come from). "
        )
        + f"The frozen reference trajectory (`{FROZEN_TRAJECTORY_TEST}`) is never run: its kills do not count.",
        "",
        "Operators: arithmetic swaps, comparison flips, constant changes (x2, /2, +1), sign flips, boolean "
        "negation, return-value replacements (the module docstring of `benchmarks/studies/mutation.py` lists "
        "them and why it is not mutmut or cosmic-ray).",
        "",
        "## Score",
        "",
        "| run | tests | killed | of which timeouts | survived | equivalent | score |",
        "|---|---|---:|---:|---:|---:|---:|",
        f"| before | mapped tests without {', '.join(f'`{w}`' for w in meta.get('without', [])) or '(none)'} "
        f"| {before['killed']} | {before['timeouts']} | {before['survived']} | {before['equivalent']} "
        f"| {_pct(before['score'])} |",
    ]
    if any(m.rerun_status for m in mutants):
        lines.append(
            f"| after | all mapped tests (survivors run again) | {after['killed']} | {after['timeouts']} "
            f"| {after['survived']} | {after['equivalent']} | {_pct(after['score'])} |"
        )
    lines += [
        "",
        "Score = killed (timeouts included) / (mutants - equivalent mutants).",
        "",
        "## Per module",
        "",
        "| module | mutants | killed before | killed after | survived after | equivalent | tests |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    by_module: dict[str, list[Mutant]] = defaultdict(list)
    for m in mutants:
        by_module[m.module].append(m)
    for module in sorted(by_module, key=lambda x: list(TARGETS).index(x) if x in TARGETS else 99):
        ms = by_module[module]
        b, a = score(ms, verdicts, after=False), score(ms, verdicts, after=True)
        tests = ", ".join(f"`{t}`" for t in TARGETS.get(module, ()))
        lines.append(
            f"| `{module}` | {len(ms)} | {b['killed']} | {a['killed']} | {a['survived']} | {a['equivalent']} | {tests} |"
        )
    ops = Counter(m.operator for m in mutants)
    lines += ["", "Mutants per operator: " + ", ".join(f"{op} {ops[op]}" for op in OPERATORS if ops[op]) + ".", ""]
    survivors = [m for m in mutants if m.status == "survived"]
    lines += ["## Survivors of the first run", ""]
    if not survivors:
        lines.append("None.")
    else:
        lines += ["| mutant | change | verdict |", "|---|---|---|"]
        for m in survivors:
            v = verdicts.get(m.id, {})
            if m.rerun_status in ("killed", "timeout"):
                verdict = f"killed by new test `{m.rerun_killed_by}`"
                if v.get("note"):
                    verdict += f": {v['note']}"
            elif v.get("verdict") == "equivalent":
                verdict = f"equivalent: {v.get('note', '')}"
            else:
                verdict = "**survives**" + (f": {v['note']}" if v.get("note") else "")
            change = f"`{m.before}` -> `{m.after}`".replace("|", "\\|")
            lines.append(f"| `{m.module}:{m.line}` ({m.operator}) | {change} | {verdict.replace('|', chr(92) + '|')} |")
    lines += ["", "## Killed mutants", "", "| mutant | change | first failing test |", "|---|---|---|"]
    for m in mutants:
        if m.status in ("killed", "timeout"):
            change = f"`{m.before}` -> `{m.after}`".replace("|", "\\|")
            by = m.killed_by if m.status == "killed" else "(timeout)"
            lines.append(f"| `{m.module}:{m.line}` ({m.operator}) | {change} | `{by}` |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- CLI


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--count", type=int, default=200, help="number of mutants sampled (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sample (default 0)")
    parser.add_argument("--modules", nargs="+", choices=list(TARGETS), help="restrict to these modules")
    parser.add_argument("--without", nargs="*", default=[], help="test files left out of the runs")
    parser.add_argument("--ids", nargs="+", help="run only these mutant ids of the sample")
    parser.add_argument("--timeout-factor", type=float, default=TIMEOUT_FACTOR)
    parser.add_argument(
        "--no-baseline",
        action="store_true",
        help="do not run each module's tests unmutated first (they must pass; the CPU limit then assumes "
        f"{DEFAULT_CPU_S:g} s per module)",
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="results directory (default results/mutation)")
    parser.add_argument("--list", action="store_true", help="print the sampled mutants and exit")
    parser.add_argument("--rerun-survivors", action="store_true", help="run the survivors of OUT/mutants.json again")
    parser.add_argument("--summary-only", action="store_true", help="rebuild OUT/summary.md from OUT/mutants.json")
    args = parser.parse_args(argv)
    with contextlib.suppress(OSError):
        os.nice(max(0, 10 - os.nice(0)))  # a shared machine: run at niceness 10
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # clean up the copy and the child on `kill`
    out: Path = args.out
    if args.summary_only or args.rerun_survivors:
        meta, mutants = _load(out)
        if args.rerun_survivors:
            survivors = [m for m in mutants if m.status == "survived"]
            print(f"running {len(survivors)} survivors again with the current tests", flush=True)
            # the recorded unmutated CPU times bound the runs (plus the slack); the test files left out of
            # the first run are checked once, unmutated
            run_mutants(
                survivors,
                rerun=True,
                timeout_factor=meta.get("timeout_factor", TIMEOUT_FACTOR),
                baseline_cpu_s=meta.get("baseline_cpu_s") or {},
                check_tests=meta.get("without", []),
            )
            commands = meta.setdefault("commands", [])
            rerun = "nice -n 10 python -m benchmarks.studies.mutation --rerun-survivors"
            if rerun not in commands:
                commands.append(rerun)
        write_results(out, meta, mutants)
        print((out / "summary.md").read_text().split("## Per module")[0])
        return 0
    mutants = sample_mutants(REPO, args.count, args.seed, args.modules)
    if args.ids:
        wanted = set(args.ids)
        mutants = [m for m in mutants if m.id in wanted]
        if len(mutants) != len(wanted):
            parser.error(f"ids not in the sample: {sorted(wanted - {m.id for m in mutants})}")
    if args.list:
        for m in mutants:
            print(f"{m.id}  {m.before!r} -> {m.after!r}")
        return 0
    command = f"python -m benchmarks.studies.mutation --count {args.count} --seed {args.seed}"
    if args.modules:
        command += " --modules " + " ".join(args.modules)
    if args.without:
        command += " --without " + " ".join(args.without)
    if args.ids:
        command += " --ids " + " ".join(args.ids)
    if args.no_baseline:
        command += " --no-baseline"
    if args.out != DEFAULT_OUT:
        command += f" --out {args.out}"
    meta = {
        "seed": args.seed,
        "count": args.count,
        "without": list(args.without),
        "timeout_factor": args.timeout_factor,
        "baseline_cpu_s": {},
        "commands": [f"nice -n 10 {command}"],
    }
    baseline = run_mutants(
        mutants,
        without=args.without,
        timeout_factor=args.timeout_factor,
        baseline_cpu_s={} if args.no_baseline else None,
        order_seed=args.seed,
        after_each=lambda: write_results(out, meta, mutants),
    )
    meta["baseline_cpu_s"] = baseline
    write_results(out, meta, mutants)
    print((out / "summary.md").read_text().split("## Per module")[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
