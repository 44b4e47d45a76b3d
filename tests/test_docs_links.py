"""Every image and relative link in README.md and docs/*.md points to a file git tracks, so
a fresh clone shows every picture and opens every page the documents name."""
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# [text](target) and ![alt](target), target up to a space or ')'; <img src="..."> too
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
IMG_TAG = re.compile(r"<img[^>]*\bsrc=\"([^\"]+)\"", re.IGNORECASE)


def documents():
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def tracked() -> set:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    return {p for p in out.stdout.decode().split("\0") if p}


def targets(doc: Path) -> list:
    text = doc.read_text(encoding="utf-8")
    text = re.sub(r"```.*?```", "", text, flags=re.DOTALL)  # code blocks are not links
    found = LINK.findall(text) + IMG_TAG.findall(text)
    return [t for t in found if not re.match(r"^[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def test_link_pattern_finds_images_and_links(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text('see [a](docs/a.md#part) and ![b](docs/gallery/b.gif "t") and '
                   '[web](https://example.org) and <img src="c.png">\n```\n[no](in/code.md)\n```\n')
    assert targets(doc) == ["docs/a.md#part", "docs/gallery/b.gif", "c.png"]


@pytest.mark.parametrize("doc", documents(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_link_and_image_resolves_to_a_tracked_file(doc):
    files = tracked()
    if not files:
        pytest.skip("not a git checkout")
    folders = {str(Path(f).parent) for f in files} | {str(p) for f in files for p in Path(f).parents}
    missing = []
    for target in targets(doc):
        rel = (doc.parent / target.split("#")[0]).resolve().relative_to(ROOT).as_posix()
        if rel not in files and rel not in folders:
            missing.append(target)
    assert not missing, f"{doc.relative_to(ROOT)}: not tracked by git: {', '.join(missing)}"
