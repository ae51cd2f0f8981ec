"""The documents show and link only files the repository has (QA: robustness.md showed three
figures that .gitignore's *.png kept out of it)."""
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# ![alt](target) and [text](target); a target with a scheme or an anchor alone is not a file
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _tracked() -> set[str]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return set(out.splitlines())


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_file_a_document_links_is_in_the_repository(doc):
    tracked = _tracked()
    targets = [t.split("#")[0] for t in LINK.findall(doc.read_text())
               if "://" not in t and not t.startswith(("#", "mailto:"))]
    missing = []
    for t in targets:
        rel = (doc.parent / t).resolve().relative_to(ROOT).as_posix()
        if rel not in tracked and not any(f.startswith(rel.rstrip("/") + "/") for f in tracked):
            missing.append(t)
    assert missing == [], f"{doc.name} links files the repository lacks: {missing}"
