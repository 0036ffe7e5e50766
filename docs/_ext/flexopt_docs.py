"""Build-time pages of the flexopt documentation (a Sphinx extension, loaded by ``docs/conf.py``).

Three things are written when the build starts (``builder-inited``), into git-ignored paths, so
that none of them can drift from the code or the notebooks:

- ``_generated/problem_keys.md``: every table and key of a problem file, read off the
  problem readers themselves. The readers of :mod:`flexopt.io.problem` check each key as it is
  read and refuse the unread ones (``TableReader.finish``), so the keys a reader reads *are* the
  keys it accepts. :func:`collect_problem_keys` records them: it wraps the public reading methods
  of :class:`~flexopt.io.problem.TableReader`, runs each registered problem kind's runner on small
  documents (one per branch of the readers: ``[plant]`` preset or num/den, the path (29) or an
  exosystem, the LQR preset or explicit weights, ...) and stops the run when the kind's last table
  has been read, before anything is solved (about a second in all).
- ``api/_generated/*.rst``: one page per subpackage, one ``automodule`` per module found on disk.
- ``examples/notebooks/*.ipynb``: each notebook of ``notebooks/``, executed (from the cache that
  ``tests/test_notebooks.py`` writes, ``FLEXOPT_NOTEBOOK_CACHE``, default ``docs/_notebooks/``)
  when the cached copy has the same cell sources, else as committed (without outputs).
"""

from __future__ import annotations

import json
import os
import pkgutil
import shutil
from contextlib import contextmanager
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
NOTEBOOK_DIR = ROOT / "notebooks"
#: environment variable naming the executed-notebook cache (shared with tests/test_notebooks.py)
CACHE_ENV = "FLEXOPT_NOTEBOOK_CACHE"
DEFAULT_CACHE = DOCS / "_notebooks"

# ----------------------------------------------------------------------------- problem-file keys
#: TableReader methods that read (and so accept) one key, and the type words the reference shows
READERS = {
    "number": "number", "integer": "integer", "string": "string", "boolean": "boolean",
    "numbers": "array of numbers", "strings": "array of strings", "matrix": "array of arrays of numbers",
    "table": "table",
}
#: per problem kind: the table whose ``finish()`` ends the kind's reading (then the run is stopped)
LAST_TABLE = {"inversion": "evaluate", "direct": "direct", "path": "path", "mpc": "mpc"}

_EVALUATE = {"arm": {}, "actuator": {}, "sensing": {}}
#: one document per branch of the readers; every kind's documents are run through its runner.
#: Tables given empty are read with their defaults, which records every key they take.
VARIANTS: dict[str, list[dict]] = {
    "inversion": [
        {"title": "t", "description": "d", "arm": {},
         "plant": {"num": [92.5, 0.0, -4.924e6, 0.0, 1.163e10], "den": [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0]},
         "inversion": {"tf": 2.7, "yf": -0.35}, "closed_loop": {}, "evaluate": _EVALUATE},
        {"plant": {"preset": "ist"}, "inversion": {"tf": 2.7, "yf": -0.35}, "limits": {"torque": 0.01},
         "objective": {}, "evaluate": {}},
        {"inversion": {"yf": -0.35}, "limits": {"torque": 0.01}, "objective": {"kind": "time"}, "evaluate": {}},
    ],
    "direct": [
        {"arm": {}, "plant": {"preset": "ist"}, "direct": {"yf": -0.35, "tf": 2.0}, "limits": {}, "objective": {},
         "robust": {"ei": [0.95]}, "evaluate": _EVALUATE},
        {"plant": {"num": [92.5, 0.0, -4.924e6, 0.0, 1.163e10], "den": [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0]},
         "direct": {"yf": -0.35, "tf": 2.0}},
    ],
    "path": [
        {"title": "t", "description": "d", "arm": {},
         "path": {"speed": 0.6, "yf": 0.3927, "omega_d": 20.0, "duration": 1.0, "model": "linear",
                  "timing": {"law": "smooth", "k": 10.0}, "lqr": {"preset": "eq30"}, "schedule": {}},
         "evaluate": _EVALUATE},
        {"path": {"speed": 0.6, "duration": 1.0, "model": "linear",
                  "exosystem": {"S": [[0.0, 1.0], [0.0, 0.0]], "Q": [1.0, 0.0], "omega0": [0.0, 1.0]},
                  "timing": {"law": "speed_assigned"}, "lqr": {"q_tip": 1e5, "R": 1.0}}},
    ],
}
_PATH_EXTRA = {"path": {"speed": 0.6, "duration": 1.0, "model": "linear",
                        "exosystem": {"S": [[0.0, 1.0], [0.0, 0.0]], "Q": [[1.0, 0.0]], "omega0": [0.0, 1.0]},
                        "timing": {"law": "smooth", "k": 10.0}, "lqr": {"q_diag": [1.0] * 6, "R": 1.0}}}
VARIANTS["path"].append(_PATH_EXTRA)
#: an [mpc] file carries a [path] table: every form of it, with an [mpc] table
VARIANTS["mpc"] = [{**doc, "mpc": {"umax": 0.2, "vmax": 2.2, "amax": 50.0, "weights": {}, "osqp": {}, "ipopt": {},
                                   "daqp": {}}} for doc in VARIANTS["path"]]


class _Parsed(Exception):
    """Raised from the kind's last ``finish()``: the document has been read, nothing solved yet."""


def _rule_words(method: str, kwargs: dict) -> list[str]:
    words = []
    for name, fmt in (("positive", "> 0"), ("nonnegative", "≥ 0"), ("nonzero", "≠ 0")):
        if kwargs.get(name):
            words.append(fmt)
    for name, fmt in (("minimum", "≥ {}"), ("maximum", "≤ {}"), ("below", "< {}")):
        if kwargs.get(name) is not None:
            words.append(fmt.format(_value(kwargs[name])))
    if kwargs.get("choices") is not None:
        words.append("one of " + ", ".join(f"`{_value(c)}`" for c in kwargs["choices"]))
    if method == "numbers" and kwargs.get("min_length", 1) > 1:
        words.append(f"at least {kwargs['min_length']} entries")
    return words


def _value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)


@contextmanager
def _recording(records: list, kind: str, variant: int):
    """Wrap TableReader's reading methods (public ones only) to append
    ``(kind, variant, table, key, method, default, rules)`` per read; restore them afterwards."""
    from flexopt.io.problem import MISSING, TableReader

    saved = {m: getattr(TableReader, m) for m in (*READERS, "finish")}
    depth: list[str] = []

    def wrap(method):
        orig = saved[method]

        def reader(self, key, default=MISSING, **rules):  # every rule is keyword-only
            if depth:  # matrix() reads its rows through readers of its own: not keys of the file
                return orig(self, key, default, **rules)
            shown = "required" if default is MISSING else ("–" if default is None else _value(default))
            records.append((kind, variant, self.name, key, method, shown, tuple(_rule_words(method, rules))))
            depth.append(key)
            try:
                return orig(self, key, default, **rules)
            finally:
                depth.pop()

        return reader

    def finish(self):
        saved["finish"](self)
        if self.name == LAST_TABLE[kind]:
            raise _Parsed

    try:
        for m in READERS:
            setattr(TableReader, m, wrap(m))
        TableReader.finish = finish
        yield
    finally:
        for m, f in saved.items():
            setattr(TableReader, m, f)


def collect_problem_keys() -> list[tuple]:
    """Every key the problem readers read, as ``(kind, variant, table, key, method, default, rules)``
    rows (``variant``: the index of the document in ``VARIANTS[kind]``).

    ``table`` is the dotted table name (``""`` for the top level), ``default`` the shown default
    (``required``, ``–`` for an optional key without one, or the value), ``rules`` the bounds and
    choices passed to the reader. A variant whose reading does not reach the kind's last table
    (a reader refused it, or the kind changed) raises ``RuntimeError``: the reference would be
    incomplete.
    """
    from flexopt.registry import PROBLEM_KINDS, runner_for

    missing = set(PROBLEM_KINDS) - set(VARIANTS)
    if missing:
        raise RuntimeError(f"docs/_ext/flexopt_docs.py: no documents for problem kinds {sorted(missing)}")
    records: list[tuple] = []
    for kind in PROBLEM_KINDS:
        for i, doc in enumerate(VARIANTS[kind]):
            found, run = runner_for(json.loads(json.dumps(doc)))
            if found != kind:
                raise RuntimeError(f"a {kind} document dispatched as {found}")
            with _recording(records, kind, i):
                try:
                    run(json.loads(json.dumps(doc)), ROOT / "docs.toml")
                except _Parsed:
                    continue
            raise RuntimeError(f"the {kind} reader did not reach [{LAST_TABLE[kind]}] for {doc}")
    return records


def problem_tables(records: list[tuple]) -> dict[str, dict[str, dict]]:
    """``{table: {key: {"types", "defaults", "rules", "kinds", "some_forms"}}}`` in the order first
    read; ``some_forms``: the key is read in some of the documents that read its table, not all (it
    belongs to one form of the table: ``num``/``den`` or ``preset``, the path (29) or an exosystem)."""
    tables: dict[str, dict[str, dict]] = {}
    readers: dict[str, set] = {}  # table -> the (kind, variant) documents that read it
    for kind, variant, table, key, method, default, rules in records:
        readers.setdefault(table, set()).add((kind, variant))
        entry = tables.setdefault(table, {}).setdefault(
            key, {"types": [], "defaults": [], "rules": [], "kinds": [], "docs": set()})
        entry["docs"].add((kind, variant))
        for field, value in (("types", READERS[method]), ("defaults", default), ("kinds", kind)):
            if value not in entry[field]:
                entry[field].append(value)
        for r in rules:
            if r not in entry["rules"]:
                entry["rules"].append(r)
    for table, keys in list(tables.items()):
        for key, e in keys.items():
            e["some_forms"] = e.pop("docs") != readers[table]
            child = f"{table}.{key}" if table else key
            if "table" in e["types"] and child not in tables:  # read, but no key of its own is
                tables[child] = {}
    return tables


#: what the reference says of tables whose keys are not fixed
PASSTHROUGH = {
    "mpc.daqp": "DAQP settings, passed through (names checked against `flexopt.mpc.spec.DAQP_SETTING_NAMES`); "
                "values are numbers, booleans or strings.",
    "mpc.osqp": "OSQP settings, passed through to OSQP; values are numbers, booleans or strings.",
    "mpc.ipopt": "IPOPT options, passed through to IPOPT; values are numbers, booleans or strings.",
}


def render_problem_keys(records: list[tuple] | None = None) -> str:
    """The problem-file reference tables, as MyST markdown."""
    records = collect_problem_keys() if records is None else records
    tables = problem_tables(records)
    out = ["<!-- generated by docs/_ext/flexopt_docs.py at build time; do not edit -->", ""]
    for table, keys in tables.items():
        parent, _, name = table.rpartition(".")
        kinds = sorted({k for e in keys.values() for k in e["kinds"]} or tables[parent][name]["kinds"])
        title = "Top level" if table == "" else f"`[{table}]`"
        out += [f"## {title}", ""]
        out += ["Read in " + ", ".join(f"`[{k}]`" for k in kinds) + " problem files.", ""]
        fields = {k: e for k, e in keys.items() if e["types"] != ["table"]}
        subs = [k for k, e in keys.items() if "table" in e["types"]]
        if subs:
            out += ["Tables: " + ", ".join(f"`[{table + '.' if table else ''}{k}]`" for k in subs) + ".", ""]
        if table in PASSTHROUGH:
            out += [PASSTHROUGH[table], ""]
        if fields:
            out += ["| key | type | default | allowed |", "| --- | --- | --- | --- |"]
            for key, e in fields.items():
                default = " or ".join(e["defaults"])
                if len(e["defaults"]) > 1:
                    default += " (depends on other keys)"
                notes = list(e["rules"])
                if e["some_forms"]:
                    notes.append("in one form of the table only")
                if sorted(e["kinds"]) != kinds:
                    notes.append("only in " + ", ".join(f"`[{k}]`" for k in sorted(e["kinds"])))
                out.append(f"| `{key}` | {' or '.join(e['types'])} | {default} | {'; '.join(notes) or '–'} |")
            out.append("")
    return "\n".join(out)


# ----------------------------------------------------------------------------- exit codes
def render_exit_codes() -> str:
    """The exception classes of :mod:`flexopt.errors` with the exit code each gives the CLI."""
    import inspect

    from flexopt import errors

    out = ["<!-- generated by docs/_ext/flexopt_docs.py at build time; do not edit -->", "",
           "| exception | exit code | is a | what it means |", "| --- | --- | --- | --- |"]
    for name in errors.__all__:
        cls = getattr(errors, name)
        if not (isinstance(cls, type) and issubclass(cls, errors.FlexoptError)):
            continue
        bases = ", ".join(f"`{b.__name__}`" for b in cls.__bases__)
        doc = (inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " ").replace("|", "\\|")
        out.append(f"| `flexopt.errors.{name}` | {cls.exit_code} | {bases} | {doc} |")
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------- API pages
def api_modules() -> dict[str, list[str]]:
    """``{subpackage or top-level module: [modules]}`` of the installed source tree."""
    import flexopt

    groups: dict[str, list[str]] = {"flexopt": ["flexopt"]}
    for info in pkgutil.walk_packages(flexopt.__path__, "flexopt."):
        if info.name.rsplit(".", 1)[-1].startswith("_"):
            continue
        parts = info.name.split(".")
        if len(parts) == 2 and not info.ispkg:
            groups["flexopt"].append(info.name)
        else:
            groups.setdefault(".".join(parts[:2]), []).append(info.name)
    return groups


def _imported_names(module: str) -> list[str]:
    """The names of ``module.__all__`` that it imports from elsewhere (a class, function or module
    defined elsewhere is documented in its own module)."""
    import importlib

    mod = importlib.import_module(module)
    names = []
    for name in getattr(mod, "__all__", []):
        obj = getattr(mod, name, None)
        if isinstance(obj, type(mod)):
            names.append(name)
        elif (callable(obj) or isinstance(obj, type)) and getattr(obj, "__module__", module) != module:
            names.append(name)
    return names


def write_api_pages(out: Path) -> None:
    import flexopt

    packages = {"flexopt"} | {i.name for i in pkgutil.walk_packages(flexopt.__path__, "flexopt.") if i.ispkg}
    out.mkdir(parents=True, exist_ok=True)
    groups = api_modules()
    for old in out.glob("*.rst"):  # only the pages of groups that no longer exist: the others are kept
        if old.stem not in groups:  # when unchanged, so that the incremental build does not re-read them
            old.unlink()
    for group, modules in groups.items():
        title = f"``{group}``" if group != "flexopt" else "``flexopt`` (top-level modules)"
        lines = [title, "=" * len(title), ""]
        for mod in modules:
            lines += [f".. automodule:: {mod}"]
            # a package re-exports its modules' names, and so do some modules: documented where defined
            if mod in packages:
                lines += ["   :no-members:"]
            elif _imported_names(mod):
                lines += [f"   :exclude-members: {', '.join(_imported_names(mod))}"]
            lines.append("")
        _write_if_changed(out / f"{group}.rst", "\n".join(lines))


# ----------------------------------------------------------------------------- notebooks
def notebook_cache() -> Path:
    return Path(os.environ.get(CACHE_ENV) or DEFAULT_CACHE)


def _sources(nb: dict) -> list[tuple[str, str]]:
    return [(c["cell_type"], "".join(c["source"]) if isinstance(c["source"], list) else c["source"])
            for c in nb["cells"]]


def pick_notebook(source: Path, cache: Path) -> tuple[dict, bool]:
    """The notebook to render: the cached executed copy if its cells' sources are the committed
    ones, else the committed notebook. Returns ``(notebook, executed)``."""
    nb = json.loads(source.read_text())
    cached = cache / source.name
    if cached.is_file():
        try:
            ex = json.loads(cached.read_text())
        except ValueError:
            return nb, False
        # the test appends one cell (which interpreter ran it): compare the committed cells only
        if _sources(ex)[: len(nb["cells"])] == _sources(nb):
            ex["cells"] = ex["cells"][: len(nb["cells"])]
            return ex, True
    return nb, False


def stage_notebooks(out: Path) -> dict[str, bool]:
    out.mkdir(parents=True, exist_ok=True)
    cache = notebook_cache()
    staged = {}
    for src in sorted(NOTEBOOK_DIR.glob("*.ipynb")):
        nb, executed = pick_notebook(src, cache)
        _write_if_changed(out / src.name, json.dumps(nb, indent=1))
        staged[src.name] = executed
    for old in out.glob("*.ipynb"):
        if old.name not in staged:
            old.unlink()
    return staged


def _write_if_changed(path: Path, text: str) -> None:
    """Leave an unchanged file alone, so that Sphinx's incremental build does not re-read it."""
    if not path.is_file() or path.read_text() != text:
        path.write_text(text)


# ----------------------------------------------------------------------------- Sphinx hooks
def _builder_inited(app) -> None:
    from sphinx.util import logging

    log = logging.getLogger(__name__)
    src = Path(app.srcdir)
    gen = src / "_generated"
    gen.mkdir(parents=True, exist_ok=True)
    _write_if_changed(gen / "problem_keys.md", render_problem_keys())
    _write_if_changed(gen / "exit_codes.md", render_exit_codes())
    write_api_pages(src / "api" / "_generated")
    staged = stage_notebooks(src / "examples" / "notebooks")
    log.info("flexopt_docs: notebooks rendered executed: %s; as committed: %s",
             ", ".join(k for k, v in staged.items() if v) or "none",
             ", ".join(k for k, v in staged.items() if not v) or "none")
    # the README's images and the committed results are linked from the pages: copy the figures used
    shutil.copy2(ROOT / "results" / "tables" / "analytic_vs_optimized.png", gen / "analytic_vs_optimized.png")


def setup(app):
    app.connect("builder-inited", _builder_inited)
    return {"parallel_read_safe": True, "parallel_write_safe": True, "version": "1"}
