"""The docs hold together: every local link in README.md, docs/ and results/ resolves, the
README stays the front door, and the trials' tables regenerate from their archived logs."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import re
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAGES = sorted([REPO / "README.md", *(REPO / "docs").glob("*.md"),
                *(REPO / "results").rglob("*.md")])
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.M | re.S)
HEADING = re.compile(r"^#{1,6} +(.+?) *$", re.M)


def links(page: Path) -> list[str]:
    """The targets of the page's markdown links outside code blocks, minus external ones."""
    text = FENCE.sub("", page.read_text())
    return [t for t in LINK.findall(text) if not re.match(r"[a-z]+:", t)]


def anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of a page (lower case, punctuation dropped, spaces to -, a
    repeated heading numbered from -1)."""
    found: set[str] = set()
    counts: dict[str, int] = {}
    for heading in HEADING.findall(FENCE.sub("", page.read_text())):
        slug = re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")
        n = counts.get(slug, 0)
        counts[slug] = n + 1
        found.add(slug if n == 0 else f"{slug}-{n}")
    return found


def test_every_local_link_resolves() -> None:
    broken = []
    for page in PAGES:
        for target in links(page):
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            if not dest.exists():
                broken.append(f"{page.relative_to(REPO)}: {target}")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                broken.append(f"{page.relative_to(REPO)}: {target} (no such heading)")
    assert not broken, "\n".join(broken)


def test_readme_is_the_front_door() -> None:
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    assert "make demo" in text and "make test" in text


def test_trial_tables_regenerate_from_the_archives() -> None:
    trials = REPO / "results" / "trials"
    assert not [p for p in trials.iterdir() if p.is_dir() and p.name != "logs"], \
        "per-trial run directories belong in the archives of results/trials/logs"
    spec = importlib.util.spec_from_file_location("trials_table", trials / "table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        table.main()
    printed = [t.strip() for t in out.getvalue().split("\n\n")]
    assert len(printed) == 5 and all(t.count("\n") > 10 for t in printed)
    readme = (trials / "README.md").read_text()
    assert [t for t in printed if t not in readme] == []


def test_every_train_config_in_the_docs_and_results_loads(tmp_path: Path) -> None:
    from orbit_trainer.config import build_configs, load_config_file

    blocks = [b for page in PAGES
              for b in re.findall(r"^```yaml\n(.*?)^```", page.read_text(), re.M | re.S)]
    assert blocks, "the docs show an orbit train --config file"
    for i, block in enumerate(blocks):
        (tmp_path / f"block{i}.yaml").write_text(block)
    files = [*tmp_path.glob("*.yaml"), *(REPO / "results").rglob("*.yaml")]
    for path in files:  # ConfigError or ValueError on a bad section, key or value
        build_configs(load_config_file(path), {})


def test_every_data_file_of_a_package_is_in_its_package_data():
    """A non-editable install (a wheel, the docker images) ships only what
    ``[tool.setuptools.package-data]`` names: every scene, suite, calibration, profile and
    checkpoint under a package must match one of its globs."""
    tables = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    missing = []
    for package, globs in tables["package-data"].items():
        shipped = {p for g in globs for p in (REPO / package).glob(g)}
        data = {p for p in (REPO / package).rglob("*") if p.is_file()
                and p.suffix in {".toml", ".json", ".yaml", ".xml", ".safetensors"}}
        missing += sorted(str(p.relative_to(REPO)) for p in data - shipped)
    assert not missing, f"not in package-data: {missing}"
