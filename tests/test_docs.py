# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The repository stands on its own: no file refers to anything outside it (tests that read
../shared/data excepted, and they skip without it), every ``doc/<file>.md`` a file names exists,
a section it quotes is a heading there, and README's links resolve. README and every doc page: each
link resolves, each doc page is linked from README, each console script, ``ros2 run`` executable,
``make`` target, option of a console script, module and repository path they name exists."""

from __future__ import annotations

from pathlib import Path
import re
import subprocess
from tests import REPO_ROOT  # noqa: E402

REPO = REPO_ROOT
#: tests that read the public data beside the repository (../shared/data) and skip without it
READS_SHARED_DATA = {'tests/test_package_xml.py', 'tests/core/drives/test_eds.py',
                     'tests/tools/test_ros_launch.py'}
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
                section = ' '.join(match.group(2).split())  # a quote may wrap across lines
                assert any(h.startswith(section) for h in _headings(doc)), \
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


#: README, the front page, and the doc pages it leads to
PAGES = [REPO / 'README.md', *sorted((REPO / 'doc').glob('*.md'))]
#: words of the form ccpr_* in the pages that are not console scripts
NOT_SCRIPTS = {'ccpr_ros', 'ccpr_ws'}


def _page(path: Path) -> str:
    return str(path.relative_to(REPO))


def _commands(text: str) -> list[str]:
    """The command lines of a page: fenced code lines (without their comment) and code spans."""
    commands, fenced = [], False
    for line in text.splitlines():
        if line.startswith('```'):
            fenced = not fenced
        elif fenced:
            commands.append(line.split(' #')[0])
        else:
            commands += re.findall(r'`([^`]+)`', line)
    return commands


def _console_scripts() -> dict[str, Path | None]:
    """Console script -> the module file of its main (None for a node: flags are ROS args)."""
    setup = (REPO / 'setup.py').read_text()
    nodes = re.findall(r"'(\w+)'", re.search(r'NODES = \[([^\]]*)\]', setup).group(1))
    tools = re.findall(r"'(ccpr_\w+)': 'ccpr_ros\.([\w.]+):main'", setup)
    assert nodes and tools, 'setup.py: no NODES or TOOLS found'
    scripts: dict[str, Path | None] = {name: None for name in nodes}
    scripts.update({name: REPO / 'ccpr_ros' / (module.replace('.', '/') + '.py')
                    for name, module in tools})
    return scripts


def test_links_resolve_in_every_page():
    linked = set()
    for path in PAGES:
        for link in re.findall(r'\]\(([^)#]+)\)', path.read_text()):
            if link.startswith('http'):
                continue
            target = (path.parent / link).resolve()
            assert target.exists(), f'{_page(path)} links {link!r}: no such file'
            linked.add(target)
    unlinked = [_page(p) for p in PAGES[1:] if p.resolve() not in linked]
    assert not unlinked, f'doc pages README does not link: {unlinked}'


def test_pages_name_existing_executables():
    scripts = _console_scripts()
    wrong = []
    for path in PAGES:
        text = path.read_text()
        for name in set(re.findall(r'(?<![\w./-])ccpr_[a-z_]+\b', text)) - NOT_SCRIPTS:
            if name not in scripts:
                wrong.append(f'{_page(path)}: {name} is no console script of setup.py')
        for name in re.findall(r'ros2 run ccpr_ros ([a-z_]+)\b', text):
            if name not in scripts:
                wrong.append(f'{_page(path)}: ros2 run ccpr_ros {name}: no such executable')
    assert not wrong, '\n'.join(wrong)


def test_pages_name_existing_make_targets():
    makefile = (REPO / 'Makefile').read_text()
    targets = set(re.findall(r'^([\w-]+):', makefile, re.MULTILINE))
    wrong = []
    for path in PAGES:
        for command in _commands(path.read_text()):
            for target in re.findall(r'(?:^|[;&]\s*)make ([\w-]+)', command.strip()):
                if target not in targets:
                    wrong.append(f'{_page(path)}: make {target}: no such target '
                                 f'(the Makefile has {sorted(targets)})')
    assert not wrong, '\n'.join(wrong)


def test_pages_name_existing_options():
    """Every --option written after a console script in a command line is one it takes."""
    scripts = _console_scripts()
    checked, wrong = 0, []
    for path in PAGES:
        for command in _commands(path.read_text()):
            command = command.replace('\\|', '/')  # an escaped | inside a table cell
            for segment in re.split(r'(?:;|&&|\|\||\||\bor\b)', command):
                match = re.match(r'(?:\S*/)?(ccpr_\w+)\b(.*)', segment.strip())
                if not match or scripts.get(match.group(1)) is None:
                    continue
                source = scripts[match.group(1)].read_text()
                for option in re.findall(r'(?<![\w-])--[a-z][\w-]*', match.group(2)):
                    checked += 1
                    if f"'{option}'" not in source:
                        wrong.append(f'{_page(path)}: {match.group(1)} has no option {option}')
    assert not wrong, '\n'.join(wrong)
    assert checked >= 30


def _module_file(parts: list[str]) -> Path | None:
    base = REPO.joinpath(*parts)
    for candidate in (base / '__init__.py', base.with_suffix('.py')):
        if candidate.is_file():
            return candidate
    return None


def test_pages_name_existing_modules_and_paths():
    wrong = []
    for path in PAGES:
        text = path.read_text()
        for dotted in re.findall(r'(?<![\w/.])ccpr_ros(?:\.\w+)+', text):
            parts = dotted.split('.')
            if _module_file(parts):
                continue
            owner = _module_file(parts[:-1])  # a module's attribute: a class, a function
            if owner is None or not re.search(rf'\b{parts[-1]}\b', owner.read_text()):
                wrong.append(f'{_page(path)}: {dotted}: no such module or attribute')
        for name in re.findall(r'(?<![\w./~-])((?:ccpr_ros|tests|scripts|config|launch|interfaces|'
                               r'doc)/[\w./-]*\w)', text):
            if not (REPO / name).exists():
                wrong.append(f'{_page(path)}: {name}: no such file or folder')
        for name in re.findall(r'`((?:core|nodes|ros|tools)/[\w/]+\.py)`', text):
            if not (REPO / 'ccpr_ros' / name).exists():
                wrong.append(f'{_page(path)}: {name}: not in ccpr_ros/')
    assert not wrong, '\n'.join(wrong)
