"""The plumbing every benchmark script shares, in one place: the argument parser (the same
``--quick`` / ``--replot`` / ``--out`` / ``--work`` flags everywhere), the results writer
(JSON written atomically with its provenance: the git commit, the parameters, the library
version and the source files it came from), figure saving, the marked-block rewriter of a
Markdown file, and the check that flags results whose sources changed since.

Provenance.  :func:`write_result` stores under the key ``"provenance"`` of the result:

* ``commit`` -- ``git rev-parse HEAD`` of the repository holding the script (None outside
  one); ``dirty`` -- those of the ``sources`` that differ from that commit (a result
  written from uncommitted code names them: its commit does not describe it);
* ``sources`` -- the script and every module of ``vctg_sim`` / ``vctg_theory`` loaded in
  the process when the result was written, as repository paths;
* ``params`` -- the run's parameters (the parsed arguments, the configuration); a path
  among the parsed arguments as :func:`repo_path` records it (relative to the
  repository, else its name), never this machine's folders;
* ``version`` -- the installed ``vctg`` distribution's version; ``python``; ``script``.

Staleness.  :func:`stale_results` reads every ``*.json`` under a results folder: a file
without a ``provenance`` record is ``"unknown provenance"`` (nothing says what made it); a
file whose recorded commit is not in the repository is ``"unknown commit"``; a file with
``dirty`` sources is ``"uncommitted sources"``; a file whose ``sources`` were changed by a
commit after the recorded one (``git rev-list <commit>..HEAD -- <sources>``) or differ in the
working tree is ``"stale"`` (the changed files listed); else ``"fresh"``.  From the shell::

    python -m vctg_sim.benchmarking --check-stale benchmarks/results

prints one line per file and exits 1 if any is stale.
"""

from __future__ import annotations

import argparse
import functools
import importlib.metadata
import json
import os
import platform
import re
import subprocess
import sys
import textwrap
from pathlib import Path

from vctg_theory.fileio import atomic_write, atomic_write_text, write_json

__all__ = [
    "PROVENANCE_KEY",
    "STATUSES",
    "benchmark_parser",
    "bullet",
    "check_stale_main",
    "git_commit",
    "library_version",
    "loaded_sources",
    "provenance",
    "read_result",
    "replace_block",
    "repo_path",
    "repo_root",
    "save_figure",
    "stale_results",
    "write_result",
]

PROVENANCE_KEY = "provenance"
#: what :func:`stale_results` can say of a result file
STATUSES = ("fresh", "stale", "uncommitted sources", "unknown commit", "unknown provenance")
#: the packages whose loaded modules are a result's sources
PACKAGES = ("vctg_sim", "vctg_theory")


# ------------------------------------------------------------------------------ git
def _git(root, *args) -> str | None:
    """stdout of ``git -C root args`` (stripped), None if git fails or is missing."""
    try:
        r = subprocess.run(
            ["git", "-C", os.fspath(root), *args], capture_output=True, text=True, check=False
        )
    except OSError:
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def repo_root(path) -> Path | None:
    """The top of the git work tree holding ``path`` (a file or folder, existing or not: its
    nearest existing folder is asked), None outside one."""
    p = Path(path).resolve()
    while not p.is_dir() and p != p.parent:
        p = p.parent
    top = _git(p, "rev-parse", "--show-toplevel")
    return Path(top) if top else None


def repo_path(path) -> str:
    """``path`` as a result records it (posix): relative to the top of the git work tree
    holding it, or -- outside every work tree -- its name only.  The one way a benchmark
    writes a path into a result (parameters, work folders, the reference table, the
    command line): a committed result must not name this machine's folders, and the
    folders above a path outside the repository name nothing on another machine.  So a
    folder of the repository reads the same from every clone and worktree
    (``benchmarks/work``), and ``/scratch/me/run1`` is recorded as ``run1``."""
    p = Path(path).resolve()
    root = repo_root(p)
    if root is not None:
        try:
            return p.relative_to(root.resolve()).as_posix()
        except ValueError:  # git's top names the tree through another link: only the name
            pass
    return p.name


def git_commit(root) -> str | None:
    """``HEAD`` of the repository at ``root`` (40 hex digits), None outside one."""
    return _git(root, "rev-parse", "HEAD") if root is not None else None


@functools.lru_cache(maxsize=1)
def library_version() -> str | None:
    """The installed ``vctg`` distribution's version (None when it is not installed)."""
    try:
        return importlib.metadata.version("vctg")
    except importlib.metadata.PackageNotFoundError:
        return None


def loaded_sources(root, script=None) -> list:
    """Repository paths (relative to ``root``, sorted) of ``script`` and of every loaded
    module of ``PACKAGES`` that lives under ``root``."""
    root = Path(root).resolve()
    out = set()
    files = [script] if script is not None else []
    for name, mod in list(sys.modules.items()):
        if name.split(".")[0] in PACKAGES:
            files.append(getattr(mod, "__file__", None))
    for f in files:
        if not f:
            continue
        try:
            out.add(Path(f).resolve().relative_to(root).as_posix())
        except ValueError:  # installed elsewhere: not this repository's file
            continue
    return sorted(out)


_SNAPSHOTS: dict = {}


def _snapshot(root) -> tuple:
    """``(commit, files differing from it)`` of the repository at ``root``, taken once per
    process: at the first call (:func:`benchmark_parser` makes it as a script starts), so
    a source edited while a long run goes on does not make its result look uncommitted,
    and one edited before it does."""
    key = os.fspath(root)
    if key not in _SNAPSHOTS:
        commit = git_commit(root)
        changed = _git(root, "diff", "--name-only", "HEAD") or "" if commit else ""
        untracked = _git(root, "ls-files", "--others", "--exclude-standard") or "" if commit else ""
        files = {f for f in (changed + "\n" + untracked).splitlines() if f}
        _SNAPSHOTS[key] = (commit, frozenset(files))
    return _SNAPSHOTS[key]


def provenance(script, params=None, root=None) -> dict:
    """The provenance record of a result made now by ``script`` (a path) with ``params``
    (anything JSON-able: the parsed arguments, the configuration); see the module
    docstring for the keys.  The commit and the uncommitted files are those of the
    process's first look at the repository (:func:`benchmark_parser`)."""
    script = Path(script).resolve()
    root = repo_root(script) if root is None else Path(root)
    commit, changed = _snapshot(root) if root is not None else (None, frozenset())
    sources = loaded_sources(root, script) if root is not None else []
    rel = script.relative_to(root).as_posix() if root is not None else script.name
    return {
        "script": rel,
        "commit": commit,
        "dirty": sorted(set(sources) & changed),
        "sources": sources,
        "params": params,
        "version": library_version(),
        "python": platform.python_version(),
    }


def _param(v):
    """A parsed argument as a result records it: a path (or a list of them) by
    :func:`repo_path`, anything else as parsed."""
    if isinstance(v, Path):
        return repo_path(v)
    if isinstance(v, (list, tuple)) and any(isinstance(x, Path) for x in v):
        return [repo_path(x) if isinstance(x, Path) else x for x in v]
    return v


def _params(params):
    if isinstance(params, argparse.Namespace):
        return {k: _param(v) for k, v in vars(params).items()}
    return params


def write_result(path, result: dict, script, params=None) -> dict:
    """Write ``result`` (a dict) as JSON to ``path`` atomically, with its provenance
    (:func:`provenance` of ``script`` and ``params``) under ``PROVENANCE_KEY``; the
    folder is made if missing.  Returns the record written."""
    if not isinstance(result, dict):
        raise TypeError(f"result must be a dict, got {type(result).__name__}")
    out = {**result, PROVENANCE_KEY: provenance(script, _params(params))}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_json(path, out)
    return out


def read_result(path, script, rerun: str = "--replot") -> dict | None:
    """The saved result at ``path``, or None after one line on stderr naming ``script``
    (its file name), the file and what to do (run it without ``rerun`` first)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        print(
            f"{Path(script).name}: {path}: cannot read the saved result ({e}); "
            f"run without {rerun} first",
            file=sys.stderr,
        )
        return None


def save_figure(fig, path, dpi: int = 110) -> None:
    """``fig`` (a matplotlib Figure) saved to ``path`` atomically, the format from the
    suffix; the folder is made if missing."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fmt = path.suffix.lstrip(".") or "png"
    atomic_write(path, lambda fh: fig.savefig(fh, format=fmt, dpi=dpi))


# ------------------------------------------------------------------------ arguments
def benchmark_parser(
    doc: str | None,
    results,
    work=None,
    quick: str | None = "small sizes, few seeds",
    readme=None,
) -> argparse.ArgumentParser:
    """The benchmarks' common parser: ``--quick`` (help ``quick``; None: no quick flag),
    ``--smoke`` (with ``--quick``: smaller still -- every code path once, numbers not meant
    to be read; the test suite's mode), ``--replot`` (redraw figures/tables from the saved
    result), ``--out DIR`` (where results go, default ``results``), ``--work DIR`` (caches
    and ensembles, default ``work`` or ``results/../work``), and with ``readme`` (a Markdown
    path) ``--readme`` (rewrite the script's marked block from the saved result) and
    ``--readme-file PATH`` (the file holding the block, default ``readme``).  The script adds
    its own flags."""
    root = repo_root(Path(results).parent if not Path(results).exists() else results)
    if root is not None:
        _snapshot(root)
    ap = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    if quick is not None:
        ap.add_argument("--quick", action="store_true", help=quick)
        ap.add_argument(
            "--smoke",
            action="store_true",
            help="with --quick: the smallest sizes that run every code path (test suite)",
        )
    ap.add_argument(
        "--replot", action="store_true", help="redraw figures and tables from the saved result"
    )
    ap.add_argument(
        "--out", type=Path, default=Path(results), help=f"result folder (default {results})"
    )
    work = Path(results).parent / "work" if work is None else Path(work)
    ap.add_argument(
        "--work", type=Path, default=work, help=f"cache and ensemble folder (default {work})"
    )
    if readme is not None:
        ap.add_argument(
            "--readme", action="store_true", help="rewrite the marked block from the saved result"
        )
        ap.add_argument(
            "--readme-file",
            type=Path,
            default=Path(readme),
            help=f"the Markdown file holding the block (default {readme})",
        )
    return ap


# ------------------------------------------------------------------- marked blocks
def bullet(paragraph: str) -> str:
    """``paragraph`` as a Markdown list item (a leading dash), wrapped at 90 columns."""
    item = textwrap.fill(
        paragraph,
        width=90,
        initial_indent="- ",
        subsequent_indent="  ",
        break_on_hyphens=False,
        break_long_words=False,
    )
    return f"\n{item}\n"


def replace_block(path, start: str, end: str, text: str, after: str | None = None) -> None:
    """Put ``text`` between the markers ``start`` and ``end`` of the Markdown file ``path``
    (written atomically); if the markers are absent and ``after`` (another marker) is
    present, insert the block right after it; a missing file is created holding the block.
    Else exit with one line naming the file and the missing marker."""
    path = Path(path)
    block = f"{start}{text}{end}"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, block + "\n")
        return
    old = path.read_text()
    if start in old and end in old:
        new = re.sub(
            re.escape(start) + r".*?" + re.escape(end), lambda _: block, old, count=1, flags=re.S
        )
    elif after is not None and after in old:
        new = old.replace(after, after + "\n" + block, 1)
    else:
        raise SystemExit(f"{path} has no {start} ... {end} markers: add them where the text goes")
    atomic_write_text(path, new)


# ------------------------------------------------------------------------ staleness
def stale_results(results_dir, root=None) -> list:
    """One record per ``*.json`` under ``results_dir`` (sorted): ``{"file", "status",
    "commit", "changed"}``, ``status`` one of :data:`STATUSES` (module docstring),
    ``changed`` the sources changed since the recorded commit."""
    results_dir = Path(results_dir)
    root = repo_root(results_dir) if root is None else Path(root)
    rows: list[dict] = []
    for f in sorted(results_dir.rglob("*.json")):
        rel = f.relative_to(results_dir).as_posix()
        try:
            data = json.loads(f.read_text())
        except (OSError, ValueError):
            data = None
        prov = data.get(PROVENANCE_KEY) if isinstance(data, dict) else None
        if not isinstance(prov, dict) or not prov.get("commit"):
            rows.append(dict(file=rel, status="unknown provenance", commit=None, changed=[]))
            continue
        commit, sources = prov["commit"], list(prov.get("sources") or [])
        row = dict(file=rel, commit=commit, changed=[])
        if root is None or _git(root, "cat-file", "-e", f"{commit}^{{commit}}") is None:
            rows.append({**row, "status": "unknown commit"})
            continue
        if prov.get("dirty"):
            rows.append({**row, "status": "uncommitted sources", "changed": list(prov["dirty"])})
            continue
        changed = set()
        if sources:
            since = _git(root, "diff", "--name-only", commit, "--", *sources)
            changed = {s for s in (since or "").splitlines() if s}
        rows.append({**row, "status": "stale" if changed else "fresh", "changed": sorted(changed)})
    return rows


def check_stale_main(argv=None) -> int:
    """``python -m vctg_sim.benchmarking --check-stale DIR``: one line per result file;
    exit status 1 if any is stale, 2 on bad arguments."""
    ap = argparse.ArgumentParser(
        prog="python -m vctg_sim.benchmarking",
        description="flag benchmark results whose sources changed since they were written",
    )
    ap.add_argument("--check-stale", type=Path, required=True, metavar="DIR")
    args = ap.parse_args(argv)
    if not args.check_stale.is_dir():
        print(f"--check-stale: {args.check_stale} is not a folder of results", file=sys.stderr)
        return 2
    rows = stale_results(args.check_stale)
    for r in rows:
        extra = f" ({', '.join(r['changed'])})" if r["changed"] else ""
        commit = (r["commit"] or "-")[:12]
        print(f"{r['status']:<20} {commit:<12} {r['file']}{extra}")
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    print(", ".join(f"{v} {k}" for k, v in counts.items() if v) or "no result files")
    return 1 if counts["stale"] else 0


if __name__ == "__main__":
    sys.exit(check_stale_main())
