"""The documentation resolves: every relative link and path in the README, the changelog, docs/,
the model cards and the benchmark READMEs points at a tracked file or folder, and every
`python -m dipcom_drake.X` named there is an importable module with a `main`, whose flags and
subcommands exist. The repository names its history by version, date or commit."""

from __future__ import annotations

import importlib
import re
import subprocess
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "dipcom_drake"

LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
CODE_SPAN = re.compile(r"`([^`\n]+)`")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*$", re.M)
COMMAND = re.compile(r"-m dipcom_drake\.([A-Za-z_][\w.]*)([^`\n]*)")
FLAG = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")
# Backticked paths checked for existence: relative ones, and those from the project root into
# tracked folders (outputs/ is what commands write, not shipped).
ROOT_FOLDERS = ("benchmarks/", "models/", "diagrams/", "dipcom_drake/", "tests/", "docs/")
PLACEHOLDER = re.compile(r"[<>{}*|$ ]|\.\.\.")


def doc_files() -> list[Path]:
    files = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
    files += sorted((ROOT / "models" / "policies").rglob("*.md"))
    files += sorted((ROOT / "benchmarks").rglob("README.md"))
    return [f for f in files if f.exists()]


def _ids(files):
    return [str(f.relative_to(ROOT)) for f in files]


DOCS = doc_files()


def slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


@lru_cache(maxsize=None)
def anchors(path: Path) -> set[str]:
    return {slug(h) for h in HEADING.findall(path.read_text())}


def _join_continued_lines(text: str) -> str:
    return re.sub(r"\\\n\s*", " ", text)


def test_the_docs_exist():
    names = {p.name for p in (ROOT / "docs").glob("*.md")}
    for page in ("architecture.md", "scenario.md", "cell.md", "tasks.md", "datasets.md",
                 "policies.md", "evaluation.md", "safety.md", "performance.md",
                 "distributed.md"):
        assert page in names
    assert (ROOT / "CHANGELOG.md").exists()
    assert len((ROOT / "README.md").read_bytes()) < 12_000, "the README is a front door"


@pytest.mark.parametrize("doc", DOCS, ids=_ids(DOCS))
def test_relative_links_resolve(doc: Path):
    text = doc.read_text()
    bad = []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        path_part, _, anchor = target.partition("#")
        resolved = (doc.parent / path_part).resolve() if path_part else doc
        if not resolved.exists():
            bad.append(f"{target} (no such file)")
        elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            bad.append(f"{target} (no heading '{anchor}')")
    assert not bad, f"{doc.relative_to(ROOT)}: broken links: {bad}"


# A registered Gymnasium id (dipcom_drake/Peg-v0) looks like a path but names an environment.
GYM_ID = re.compile(r"dipcom_drake/[A-Za-z]+-v\d+")


@pytest.mark.parametrize("doc", DOCS, ids=_ids(DOCS))
def test_named_paths_exist(doc: Path):
    bad = []
    for span in CODE_SPAN.findall(doc.read_text()):
        if PLACEHOLDER.search(span) or "/" not in span or GYM_ID.fullmatch(span):
            continue
        if span.startswith(("../", "./")):
            base = doc.parent
        elif span.startswith(ROOT_FOLDERS):
            base = ROOT
        else:
            continue
        if not (base / span.split("#")[0].split("::")[0]).exists():
            bad.append(span)
    assert not bad, f"{doc.relative_to(ROOT)}: named paths that do not exist: {bad}"


def _commands() -> list[tuple[str, str, str]]:
    found = []
    for doc in DOCS:
        for module, rest in COMMAND.findall(_join_continued_lines(doc.read_text())):
            found.append((str(doc.relative_to(ROOT)), module.rstrip("."), rest))
    return found


COMMANDS = _commands()


@lru_cache(maxsize=None)
def _module_source(module: str) -> str:
    path = PACKAGE / (module.replace(".", "/") + ".py")
    if not path.exists():
        path = PACKAGE / module.replace(".", "/") / "__main__.py"
    return path.read_text() if path.exists() else ""


# Flags a module gets from a shared parser builder.
SHARED_SOURCES = ("engine",)


def _known_flag(module: str, flag: str) -> bool:
    sources = [_module_source(module)] + [_module_source(m) for m in SHARED_SOURCES]
    names = {flag}
    if flag.startswith("--no-"):
        names.add("--" + flag[len("--no-"):])  # argparse.BooleanOptionalAction
    return any(f'"{name}"' in src for src in sources for name in names)


def test_docs_name_commands():
    assert {m for _, m, _ in COMMANDS} >= {"simulate", "collect", "train", "offline", "evaluate",
                                           "benchmark"}


@pytest.mark.parametrize("module", sorted({m for _, m, _ in COMMANDS}))
def test_named_modules_have_a_main(module: str):
    mod = importlib.import_module(f"dipcom_drake.{module}")
    assert callable(getattr(mod, "main", None)), f"dipcom_drake.{module} has no main()"


@pytest.mark.parametrize("where,module,rest", COMMANDS,
                         ids=[f"{w}:{m}:{i}" for i, (w, m, _) in enumerate(COMMANDS)])
def test_named_flags_and_subcommands_exist(where: str, module: str, rest: str):
    source = _module_source(module)
    assert source, f"{where}: dipcom_drake.{module} is not a module file"
    unknown = [f for f in FLAG.findall(rest) if not _known_flag(module, f)]
    assert not unknown, f"{where}: python -m dipcom_drake.{module}: unknown flags {unknown}"
    words = rest.split()
    if "add_subparsers" in source and words and re.fullmatch(r"[a-z][a-z-]*", words[0]):
        assert f'"{words[0]}"' in source, f"{where}: {module} has no subcommand {words[0]}"
    if module == "benchmark":
        from dipcom_drake.benchmark import EXTRA_SECTIONS, SECTIONS

        for word in words:
            if word.startswith("-"):
                break
            assert word in ("all", *SECTIONS, *EXTRA_SECTIONS), f"{where}: no section {word}"


def test_docs_map_names_every_page():
    readme = (ROOT / "README.md").read_text()
    for page in sorted((ROOT / "docs").glob("*.md")):
        assert f"docs/{page.name}" in readme, f"README's docs map leaves out docs/{page.name}"


def tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    return out.stdout.split()


def test_the_version_is_one_and_the_changelog_names_it():
    import dipcom_drake

    version = re.search(r'^version = "([^"]+)"', (ROOT / "pyproject.toml").read_text(), re.M)
    assert version.group(1) == dipcom_drake.__version__
    release = re.match(r"\d+\.\d+\.\d+", dipcom_drake.__version__).group(0)
    headings = HEADING.findall((ROOT / "CHANGELOG.md").read_text())
    assert any(h.startswith(release) for h in headings), f"CHANGELOG.md has no {release} entry"


# History is named by version, date or commit, never by the team's own work labels.
PROCESS_TEXT = re.compile(r"\bsessions?[ _-]?#?\d|\bissues?[ _-]?#?\d|\bhelpers?\b", re.I)
# In prose and records (not code, where `session` is a teleoperation, Ray or POSIX session).
PROSE_SUFFIXES = (".md", ".json", ".csv", ".yaml", ".yml", ".txt")
PROCESS_PROSE = re.compile(r"\bsessions?\b", re.I)
# A path component named after a work label: `session...`, `issue-13`, `s12`, `peg_s8`.
PROCESS_PATH = re.compile(r"session|issue[_-]?\d|helper|(^|[_-])s\d{1,2}($|[_.-])", re.I)
# Machine paths in committed results, cards and metadata.
ABSOLUTE_PATH = re.compile(r"(?<![\w.~])/(?:work|tmp|root|home|Users|mnt|scratch)/")
RECORD_SUFFIXES = (".md", ".json", ".csv")


def _text(path: str) -> str | None:
    try:
        return (ROOT / path).read_text()
    except (UnicodeDecodeError, FileNotFoundError, IsADirectoryError):
        return None


def test_no_tracked_path_names_a_work_label():
    bad = [p for p in tracked_files() if any(PROCESS_PATH.search(part) for part in p.split("/"))]
    assert not bad, f"paths named after a work session or issue: {bad[:20]}"


def test_no_tracked_text_names_a_work_label():
    bad = []
    for path in tracked_files():
        text = _text(path) if path != "tests/test_docs.py" else None  # its own patterns
        if text is None:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if PROCESS_TEXT.search(line) or (path.endswith(PROSE_SUFFIXES)
                                             and PROCESS_PROSE.search(line)):
                bad.append(f"{path}:{number}: {line.strip()[:100]}")
    assert not bad, "text that names a work session, an issue number or a helper:\n" + \
        "\n".join(bad[:30])


def test_committed_records_hold_no_machine_paths():
    bad = []
    for path in tracked_files():
        in_records = path.startswith(("models/", "benchmarks/", "docs/"))
        if not (in_records and path.endswith(RECORD_SUFFIXES)
                or path in ("README.md", "CHANGELOG.md")):
            continue
        text = _text(path) or ""
        for number, line in enumerate(text.splitlines(), 1):
            if ABSOLUTE_PATH.search(line):
                bad.append(f"{path}:{number}: {line.strip()[:100]}")
    assert not bad, "absolute machine paths in committed records:\n" + "\n".join(bad[:30])


def test_the_readme_keeps_the_quick_start_and_ci_runs_its_test_command():
    readme = (ROOT / "README.md").read_text()
    test_command = 'pip install -e ".[test]" && python -m pytest -q'
    assert "pip install -e . && python -m dipcom_drake.simulate --task peg" in readme
    assert test_command in readme
    assert test_command in (ROOT / ".ci" / "run").read_text()
