# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_workspace`` end to end: the map file, the figure and both point clouds."""

import numpy as np
import pytest

from ccpr_ros.core.model import workspace
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.tools.workspace import CLOUD_TOPIC, main


def test_workspace_tool_writes_map_figure_and_clouds(tmp_path, capsys):
    out = tmp_path / 'ws'
    assert main(['--resolution', '0.05', '--disturbance', 'wind', '--set', 'carrier.mass=10',
                 '--out', str(out)]) == 0
    assert 'of the box is wrench-feasible' in capsys.readouterr().out
    data = np.load(out / 'workspace.npz')
    x, y, z = data['x'], data['y'], data['z']
    assert data['feasible'].shape == data['margin'].shape == (x.size, y.size, z.size) \
        == (61, 25, 25)
    assert float(data['carrier_mass']) == 10.0
    np.testing.assert_allclose(np.abs(data['disturbance_forces'][:, 0]), 259.8, atol=0.01)
    rig = load_rig(overrides={'carrier.mass': 10.0})
    expected, _ = workspace.feasibility_map(rig, x, y, z, workspace.parse_disturbance('wind', rig))
    np.testing.assert_array_equal(data['feasible'], expected)
    assert (out / 'workspace_slices.png').stat().st_size > 20_000
    # PCD: the shell of the feasible set, x y z margin as float32.
    raw = (out / 'workspace.pcd').read_bytes()
    header, _, body = raw.partition(b'DATA binary\n')
    shell = workspace.surface(data['feasible'])
    assert f'POINTS {shell.sum()}'.encode() in header
    cloud = np.frombuffer(body, dtype='<f4').reshape(-1, 4)
    i, j, k = np.nonzero(shell)
    np.testing.assert_allclose(cloud[:, :3], np.column_stack([x[i], y[j], z[k]]), atol=1e-6)
    assert np.all(cloud[:, 3] >= 0.0)  # feasible points have a non-negative margin
    # The same points as a PointCloud2 in a ROS 2 bag that an independent reader decodes.
    from mcap_ros2.reader import read_ros2_messages
    messages = list(read_ros2_messages(str(out / 'workspace_cloud' / 'workspace_cloud_0.mcap')))
    assert len(messages) == 1 and messages[0].channel.topic == CLOUD_TOPIC
    msg = messages[0].ros_msg
    assert msg.header.frame_id == 'world' and msg.width == len(cloud)
    np.testing.assert_array_equal(np.frombuffer(bytes(msg.data), dtype='<f4').reshape(-1, 4),
                                  cloud)
    assert (out / 'workspace_cloud' / 'metadata.yaml').is_file()


@pytest.mark.parametrize('args, words', [
    (['--disturbance', 'gale'], "--disturbance 'gale': expected none"),
    (['--resolution', '-1'], '--resolution must be in'),
    (['--set', 'carrier.mass=-1'], 'carrier.mass must be > 0'),
    (['--dask', 'local:x'], "--dask 'local:x': expected"),
])
def test_workspace_tool_refuses_bad_arguments(tmp_path, capsys, args, words):
    assert main(args + ['--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err
    assert words in err and 'Traceback' not in err
    assert not (tmp_path / 'o').exists()
