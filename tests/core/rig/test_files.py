# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Bad input files and arguments: refused with a message naming the file and the limit, before
anything is read past the limit or run, with no traceback and bounded memory."""

import os
import re
from pathlib import Path
import subprocess
import sys

import pytest

from ccpr_ros.core.rig import files
from ccpr_ros.core.drives.profile import load_profile
from ccpr_ros.core.drives.settings import load_can_settings
from ccpr_ros.core.rig.config import load_rig, read_parameter_file
from ccpr_ros.core.model.disturbance import CsvDisturbance
from ccpr_ros.core.rig.errors import ConfigError, ScenarioError
from ccpr_ros.core.studies.scenario import load_scenario
from ccpr_ros.tools.scenario import main as scenario_main
from tests import REPO_ROOT  # noqa: E402

ROOT = REPO_ROOT
PAPER = ROOT / 'config' / 'scenarios' / 'paper.yaml'
GOOD = ('scenario: {model: paper, start: [1.8, 0.3, -0.3], goal: [1.2, 0.9, -0.9], '
        'duration: 0.2}\n')


def _fifo(tmp_path):
    path = tmp_path / 'pipe.yaml'
    os.mkfifo(path)
    return path


def _binary(tmp_path):
    path = tmp_path / 'binary.yaml'
    path.write_bytes(b'scenario:\x00\x01\x02' + bytes(range(256)))
    return path


def _latin1(tmp_path):
    path = tmp_path / 'latin1.yaml'
    path.write_bytes('# caf\u00e9\n'.encode('latin-1') + GOOD.encode())
    return path


def _huge(tmp_path):
    path = tmp_path / 'huge.yaml'
    with path.open('wb') as handle:  # sparse: costs no disk
        handle.truncate(max(files.MAX_YAML_BYTES, files.MAX_CSV_BYTES) + 1)
    return path


BAD_FILES = {
    'device': (lambda tmp: Path('/dev/zero'), 'is a character device, not a regular file'),
    'folder': (lambda tmp: tmp, 'is a folder, not a regular file'),
    'fifo': (_fifo, 'is a named pipe, not a regular file'),
    'binary': (_binary, r'is binary \(a NUL byte at offset 9\)'),
    'latin1': (_latin1, r'is not utf-8 text \(invalid byte at offset 5\)'),
    'huge': (_huge, r'is 256.0 MiB, over the limit of (4.0|256.0) MiB'),
    'missing': (lambda tmp: tmp / 'nope.yaml', 'cannot read .* No such file'),
}


@pytest.mark.parametrize('case', sorted(BAD_FILES))
def test_every_input_file_reader_refuses_bad_files(tmp_path, case):
    make, words = BAD_FILES[case]
    path = make(tmp_path)
    loaders = [
        (lambda p: load_scenario(p), ScenarioError, 'scenario file'),
        (lambda p: read_parameter_file(p), ConfigError, 'parameter file'),
        (lambda p: load_rig(p), ConfigError, 'parameter file'),
        (lambda p: load_can_settings(p), ConfigError, 'parameter file'),
        (lambda p: load_profile(p), ConfigError, 'drive profile'),
        (lambda p: CsvDisturbance.from_file(p), ConfigError, 'disturbance file'),
    ]
    for load, error, what in loaders:
        with pytest.raises(error, match=f'{what} {path}.*' if case != 'missing' else words) \
                as info:
            load(path)
        assert re.search(words, str(info.value)), (what, str(info.value))


def test_eds_is_read_through_the_guard_and_may_be_latin1(tmp_path):
    profile = load_profile()
    binary = _binary(tmp_path)
    bad = profile.__class__(**{**profile.__dict__, 'eds': str(binary)})
    with pytest.raises(ConfigError, match='EDS file .* is binary'):
        bad.object_dictionary(1)
    from canopen.objectdictionary import export_od
    exported = tmp_path / 'standard.eds'
    export_od(profile.object_dictionary(1), str(exported))
    latin = tmp_path / 'vendor.eds'  # a vendor's Latin-1 comment (a degree sign)
    latin.write_bytes(exported.read_bytes().replace(b'[DeviceInfo]', b'; 25 \xb0C\n[DeviceInfo]',
                                                   1))
    assert b'\xb0' in latin.read_bytes()
    good = profile.__class__(**{**profile.__dict__, 'eds': str(latin)})
    assert 0x6040 in good.object_dictionary(1)


def test_deep_yaml_nesting_is_refused_not_a_recursion_traceback(tmp_path):
    path = tmp_path / 'deep.yaml'
    path.write_text('scenario: ' + '[' * 50_000)
    with pytest.raises(ScenarioError, match='nested too deeply|not valid YAML'):
        load_scenario(path)


def test_dev_zero_is_refused_at_once_with_bounded_memory(tmp_path):
    # The case: `ccpr_scenario /dev/zero` grew to 19 GB. Run the real console entry in a
    # child under a 3 GB address-space limit; it must refuse, not read.
    code = ('import resource, sys\n'
            'resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))\n'
            'from ccpr_ros.tools.scenario import main\n'
            'code = main(sys.argv[1:])\n'
            # the child's own peak (VmHWM starts anew at exec; ru_maxrss can carry the
            # parent's peak over a vfork + exec)
            'print("maxrss_kb", next(int(line.split()[1]) for line in open("/proc/self/status")\n'
            '                         if line.startswith("VmHWM:")))\n'
            'sys.exit(code)\n')
    proc = subprocess.run([sys.executable, '-c', code, '/dev/zero', '--out', str(tmp_path / 'o')],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert 'scenario file /dev/zero is a character device, not a regular file' in proc.stderr
    assert 'Traceback' not in proc.stderr
    rss_mb = int(proc.stdout.split('maxrss_kb')[1]) / 1024
    assert rss_mb < 400, rss_mb  # the interpreter with numpy and numba imported: ~150 MB
    assert not (tmp_path / 'o').exists()


def _cli(tmp_path, capsys, *args):
    code = scenario_main(list(args))
    err = capsys.readouterr().err
    assert 'Traceback' not in err
    return code, err


@pytest.mark.parametrize('make', ['binary', 'huge', 'folder'])
def test_cli_refuses_a_bad_scenario_file(tmp_path, capsys, make):
    path = BAD_FILES[make][0](tmp_path)
    code, err = _cli(tmp_path, capsys, str(path), '--out', str(tmp_path / 'o'))
    assert code == 2
    assert err.startswith(f'ccpr_scenario: error: scenario file {path}')
    assert not (tmp_path / 'o').exists()


def test_cli_refuses_an_out_that_is_a_file_or_unwritable(tmp_path, capsys):
    target = tmp_path / 'taken'
    target.write_text('keep me')
    code, err = _cli(tmp_path, capsys, str(PAPER), '--out', str(target))
    assert code == 2 and f'--out {target} is a file, not a folder' in err
    assert target.read_text() == 'keep me'
    code, err = _cli(tmp_path, capsys, str(PAPER), '--out', str(target / 'sub'))
    assert code == 2 and f'--out {target / "sub"}: cannot write there: Not a directory' in err


@pytest.mark.parametrize('sweeps, words', [
    (['carrier.mass='], r"no values after carrier.mass="),
    (['carrier.mass=1,,2'], 'an empty value at position 2'),
    (['carrier.mass=1,2', 'carrier.mass=3'], 'carrier.mass is given more than once'),
    (['=1,2'], 'expected key=v1,v2'),
    (['carrier.mass=[1'], 'carrier.mass: cannot parse'),
])
def test_cli_refuses_a_bad_sweep_argument(tmp_path, capsys, sweeps, words):
    args = [a for s in sweeps for a in ('--sweep', s)]
    code, err = _cli(tmp_path, capsys, str(PAPER), '--out', str(tmp_path / 'o'), *args)
    assert code == 2, err
    assert re.search(words, err), err
    assert not (tmp_path / 'o').exists()


@pytest.mark.parametrize('section, words', [
    ('sweep:\n', r"'sweep:' must be a mapping with 'parameters:'.*got None"),
    ('sweep: [1, 2]\n', r"'sweep:' must be a mapping.*got \[1, 2\]"),
    ('sweep: {carrier.mass: [1.0, 2.0]}\n', r'unknown key sweep.carrier.mass'),
    ('sweep: {mode: grid}\n', r'got parameters: None'),
    ('sweep: {parameters: {}}\n', r'got parameters: \{\}'),
    ('sweep: {parameters: {carrier.mass: 5.0}}\n', 'must be a non-empty list, got 5.0'),
    ('sweep: {mode: lists, parameters: {carrier.mass: [1.0]}}\n', 'sweep.mode must be one of'),
    ('sweep: {parameters: {' + ', '.join(f'control.kp: [{",".join(["1"] * 10)}]'
                                         .replace('control.kp', k) for k in
                                         ['carrier.mass', 'gravity', 'winch.radius',
                                          'winch.inertia', 'motor.voltage_limit',
                                          'control.kp', 'control.kd', 'rope.tension_max'])
     + '}}\n', 'the sweep has 100,000,000 variants, over the limit of 10,000,000'),
    ('montecarlo: {seed: 1, samples: 5, parameters: {joints: {distribution: normal, std: 1}}}\n',
     'montecarlo.parameters.joints: not a number key'),
    ('montecarlo: {seed: 1, samples: 0, parameters: {}}\n', 'montecarlo.samples must be'),
    ('montecarlo: {seed: 1, samples: 5, parameters: {carrier.mass: {distribution: gauss}}}\n',
     'distribution: D, ...} with D one of'),
    ('montecarlo: {seed: 1, samples: 5, parameters: {carrier.mass: {distribution: uniform, '
     'low: 2}}}\n', "a uniform distribution needs 'high'"),
    ('montecarlo: {seed: 1, samples: 5, parameters: {carrier.mass: {distribution: relative, '
     'percent: 150}}}\n', r'percent must be in \[0, 100\)'),
    ('sweep: {parameters: {carrier.mass: [1.0]}}\nmontecarlo: {seed: 1, samples: 5, '
     'parameters: {carrier.mass: {distribution: relative, percent: 1}}}\n',
     'a sweep: or a montecarlo: section, not both'),
])
def test_malformed_sweep_and_montecarlo_sections_are_refused(tmp_path, capsys, section, words):
    path = tmp_path / 'bad.yaml'
    path.write_text(GOOD + section)
    code, err = _cli(tmp_path, capsys, str(path), '--out', str(tmp_path / 'o'))
    assert code == 2, err
    assert re.search(words, err), err
    assert not (tmp_path / 'o').exists()


def test_a_sampled_value_the_rig_refuses_names_the_sample(tmp_path, capsys):
    path = tmp_path / 'mc.yaml'
    path.write_text(GOOD + 'montecarlo: {seed: 3, samples: 50, parameters: {carrier.mass: '
                    '{distribution: normal, mean: 0.5, std: 1.0}}}\n')
    code, err = _cli(tmp_path, capsys, str(path), '--out', str(tmp_path / 'o'))
    assert code == 2, err
    assert re.search(r'variant \d+ \(carrier.mass=-[\d.]+\).*carrier.mass must '
                                   r'be > 0', err), err
    assert not (tmp_path / 'o').exists()


def test_set_with_unparsable_scenario_value(tmp_path, capsys):
    code, err = _cli(tmp_path, capsys, str(PAPER), '--set', 'scenario.duration=[',
                     '--out', str(tmp_path / 'o'))
    assert code == 2 and "--set 'scenario.duration=['" in err
