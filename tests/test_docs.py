# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The repository stands on its own: no file refers to anything outside it (tests that read
../shared/data excepted, and they skip without it), every ``doc/<file>.md`` a file names exists,
a section it quotes is a heading there, and README's links resolve."""

from __future__ import annotations

from pathlib import Path
import re
import subprocess
from tests import REPO_ROOT  # noqa: E402

REPO = REPO_ROOT
#: tests that read the public data beside the repository (../shared/data) and skip without it
READS_SHARED_DATA = {'tests/test_package_xml.py', 'tests/core/drives/test_eds.py'}
OUTSIDE = re.compile(r'\.\./shared|shared/(research|seed|data)|DESIGN\.md|paper_model\.md|'
                     r'(?<!doc/)\bperformance\.md')
DOC_REFERENCE = re.compile(r'doc/(\w+)\.md(?:,? *(?:section )?"([^"]+)")?')


def tracked_files() -> list[Path]:
    listed = subprocess.run(['git', 'ls-files'], cwd=REPO, capture_output=True, text=True)
    names = listed.stdout.split() if listed.returncode == 0 else [
        str(p.relative_to(REPO)) for p in REPO.rglob('*') if p.is_file() and '.git' not in p.parts]
    files = [REPO / n for n in names if (REPO / n).is_file()]
    files += [p for p in (REPO / 'doc').glob('*.md') if p not in files]  # new, not yet added
    return [p for p in files if p.suffix in ('.py', '.md', '.yaml', '.rst', '.txt', '.xml', '.cfg',
                                             '.json', '.rviz', '') and p.stat().st_size < 10**6]


def _text(path: Path) -> str:
    try:
        return path.read_text()
    except UnicodeDecodeError:
        return ''


def test_no_file_refers_outside_the_repository():
    found = []
    for path in tracked_files():
        name = str(path.relative_to(REPO))
        if name in READS_SHARED_DATA or name == 'tests/test_docs.py':
            continue
        for number, line in enumerate(_text(path).splitlines(), start=1):
            if OUTSIDE.search(line):
                found.append(f'{name}:{number}: {line.strip()}')
    assert not found, 'references to files outside the repository:\n' + '\n'.join(found)


def _headings(path: Path) -> list[str]:
    return [line.lstrip('#').strip() for line in path.read_text().splitlines()
            if line.startswith('#')]


def test_doc_references_resolve():
    checked = 0
    for path in tracked_files():
        for match in DOC_REFERENCE.finditer(_text(path)):
            doc = REPO / 'doc' / f'{match.group(1)}.md'
            where = f'{path.relative_to(REPO)} names {match.group(0)!r}'
            assert doc.is_file(), where
            if match.group(2):
                assert any(h.startswith(match.group(2)) for h in _headings(doc)), \
                    f'{where}: no such heading in {doc.name}: {_headings(doc)}'
            checked += 1
    assert checked >= 20


def test_readme_links_resolve():
    readme = (REPO / 'README.md').read_text()
    links = re.findall(r'\]\(([^)#]+)\)', readme)
    assert {'doc/design.md', 'doc/model.md', 'doc/performance.md', 'LICENSE'} <= set(links)
    for link in links:
        if not link.startswith('http'):
            assert (REPO / link).exists(), link
