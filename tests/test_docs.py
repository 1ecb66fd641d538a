"""The documents a reader is pointed to exist: every repository path cited in code, configs and docs."""
from __future__ import annotations

import re

from support import REPO

# a path into the repository: one of its top-level folders, then a file with an extension we ship
CITED = re.compile(r"(?<![\w/.-])((?:docs|config|tests|benchmarks|systemd|drivers|rtctl)/[\w./@-]+"
                   r"\.(?:md|yaml|csv|py|service))\b")
PLACEHOLDER = re.compile(r"[A-Z]{3,}")     # config/controllers/NAME.yaml
INSTALLED_ONLY = ("rtctl/drivers/", "rtctl/bundled_config/")   # names in site-packages, not in the checkout


def sources():
    for pattern in ("rtctl/**/*.py", "drivers/**/*.py", "benchmarks/*.py", "tests/*.py", "config/**/*.yaml",
                    "systemd/*", "docs/*.md", "README.md", ".ci/run"):
        yield from REPO.glob(pattern)


def cited_paths(text: str) -> set[str]:
    text = text.split("## What moved in")[0]      # architecture.md's table of old paths is history
    return {m for m in CITED.findall(text) if not PLACEHOLDER.search(m) and not m.startswith(INSTALLED_ONLY)}


def test_every_repository_path_cited_in_code_configs_and_docs_exists():
    missing = sorted(f"{src.relative_to(REPO)}: {path}" for src in sources() if src.is_file()
                     for path in cited_paths(src.read_text()) if not (REPO / path).exists())
    assert missing == []


def test_nothing_cites_a_document_outside_the_repository():
    """reference.md and the shared folder are not shipped: a reader of the code cannot open them."""
    outside = sorted(str(src.relative_to(REPO)) for src in sources() if src.is_file()
                     and src.name != "test_docs.py" and re.search(r"reference\.md|\.\./shared", src.read_text()))
    assert outside == []
