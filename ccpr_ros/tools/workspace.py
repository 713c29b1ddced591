# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_workspace``: map where in the box four bounded rope tensions hold the carrier.

Examples::

    ccpr_workspace --out out/workspace                          # gravity only, 1 cm grid
    ccpr_workspace --disturbance wind --out out/workspace_wind  # the paper's wind, both ways
    ccpr_workspace --disturbance constant:0,50,0 --set carrier.mass=20 --resolution 0.02
    ccpr_workspace --disturbance wind --resolution 0.005 --dask local:2

Writes to ``--out``:

* ``workspace.npz``: ``x``, ``y``, ``z`` (grid axes in ``world`` [m]), ``feasible`` (bool,
  shape (len(x), len(y), len(z))), ``margin`` (float32 [N], the least distance of the best
  tensions to their bounds over the disturbance set; < 0 where infeasible), and
  ``disturbance_forces`` (the extreme forces on the carrier [N]) with ``tension_min``,
  ``tension_max``, ``carrier_mass``;
* ``workspace_slices.png``: the margin on horizontal slices and two vertical ones, and the
  feasible share by depth;
* ``workspace.pcd``: the feasible set's shell (or all of it with ``--cloud all``) as a binary
  PCD point cloud with fields x y z margin (PCL, CloudCompare, Open3D);
* ``workspace_cloud/``: the same points as one ``sensor_msgs/PointCloud2`` on
  ``/ccpr/workspace_cloud`` (frame ``world``) in a ROS 2 bag (MCAP): open it in Foxglove, or
  ``ros2 bag play --loop out/workspace/workspace_cloud`` for RViz.
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
import sys
import time

import numpy as np

from ccpr_ros.core.model import workspace
from ccpr_ros.core.rig.config import load_rig, parse_value, Rig
from ccpr_ros.core.rig.errors import CcprError, ConfigError
from ccpr_ros.tools.scenario import output_dir, OutputError

CLOUD_TOPIC = '/ccpr/workspace_cloud'


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='ccpr_workspace', description=__doc__.split('\n')[0],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--resolution', type=float, default=0.01,
                        help='grid spacing [m] (default: %(default)s)')
    parser.add_argument('--disturbance', default='none',
                        help=f'force set on the carrier: {workspace.DISTURBANCE_FORMS} '
                             '(default: %(default)s)')
    parser.add_argument('--set', dest='sets', action='append', default=[], metavar='KEY=VALUE',
                        help='override a ccpr.yaml key (carrier.mass=20); repeatable')
    parser.add_argument('--params-file',
                        help='rig parameter file (default: the shipped ccpr.yaml)')
    parser.add_argument('--cloud', choices=('surface', 'all', 'none'), default='surface',
                        help='points in the point clouds (default: the feasible set\'s shell)')
    parser.add_argument('--dask', metavar='local:N|ADDRESS',
                        help='map slabs of x on a Dask cluster (local:N or a scheduler address)')
    parser.add_argument('--out', default='out/workspace',
                        help='output folder (default: %(default)s)')
    parser.add_argument('--no-figures', action='store_true', help='skip the PNG figure')
    return parser


def _rig(args: argparse.Namespace) -> Rig:
    overrides = {}
    for item in args.sets:
        key, sep, text = item.partition('=')
        if not sep or not key.strip():
            raise ConfigError(f'--set {item!r}: expected key=value')
        overrides[key.strip()] = parse_value(key.strip(), text)
    return load_rig(args.params_file, overrides)


def write_pcd(path: Path, points: np.ndarray, margin: np.ndarray) -> Path:
    """Binary PCD v0.7 (fields x y z margin, float32, little-endian)."""
    data = np.empty(len(points), dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'),
                                        ('margin', '<f4')])
    for k, name in enumerate('xyz'):
        data[name] = points[:, k]
    data['margin'] = margin
    header = ('# .PCD v0.7 - Point Cloud Data file format (ccpr_workspace)\n'
              'VERSION 0.7\nFIELDS x y z margin\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n'
              f'WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\n'
              'DATA binary\n')
    with path.open('wb') as handle:
        handle.write(header.encode('ascii'))
        handle.write(data.tobytes())
    return path


def write_cloud_bag(folder: Path, points: np.ndarray, margin: np.ndarray, frame: str) -> Path:
    """One ``sensor_msgs/PointCloud2`` (x y z margin, float32) in a ROS 2 bag (MCAP)."""
    import shutil

    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import PointCloud2, PointField

    from ccpr_ros.ros.bag.rosbag2 import BagWriter

    msg = PointCloud2()
    msg.header.frame_id = frame
    msg.height = 1
    msg.width = len(points)
    msg.fields = [PointField(name=name, offset=4 * k, datatype=PointField.FLOAT32, count=1)
                  for k, name in enumerate(('x', 'y', 'z', 'margin'))]
    msg.is_bigendian = False
    msg.point_step = 16
    msg.row_step = 16 * len(points)
    cloud = np.column_stack([points, margin]).astype('<f4')
    msg.data = cloud.tobytes()
    msg.is_dense = True
    if folder.exists():
        shutil.rmtree(folder)
    writer = BagWriter(folder)
    writer.add_topic(CLOUD_TOPIC, 'sensor_msgs/msg/PointCloud2')
    now = time.time_ns()  # a map has no time of its own: stamped when written
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 10 ** 9)
    writer.write(CLOUD_TOPIC, serialize_message(msg), log_time=now, publish_time=now)
    return writer.close()


def save_slices(path: Path, x: np.ndarray, y: np.ndarray, z: np.ndarray, feasible: np.ndarray,
                margin: np.ndarray, rig: Rig, title: str) -> Path:
    """Margin maps on the most feasible depth and z = -0.3, -0.9 m (the paper's start and end
    depths; nearest grid planes), on the mid xz and yz planes, and the feasible share by depth."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    limit = max(1.0, float(np.nanmax(np.abs(np.clip(margin, -rig.rope.tension_max, None)))))
    style = dict(cmap='RdBu', vmin=-limit, vmax=limit, shading='nearest')
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    shown = None
    best = float(z[int(np.argmax(feasible.mean(axis=(0, 1))))])
    for ax, depth in zip(axes[0], (best, -0.3, -0.9)):  # the most feasible depth, the paper's
        k = int(np.argmin(np.abs(z - depth)))
        shown = ax.pcolormesh(x, y, margin[:, :, k].T, **style)
        if feasible[:, :, k].any() and not feasible[:, :, k].all():
            ax.contour(x, y, feasible[:, :, k].T.astype(float), levels=[0.5], colors='k',
                       linewidths=1)
        ax.set_title(f'z = {z[k]:.2f} m: {100 * feasible[:, :, k].mean():.1f} % feasible')
        ax.set_xlabel('x [m]')
        ax.set_ylabel('y [m]')
        ax.set_aspect('equal')
    j = int(np.argmin(np.abs(y - rig.box[1] / 2)))
    axes[1, 0].pcolormesh(x, z, margin[:, j, :].T, **style)
    axes[1, 0].set_title(f'y = {y[j]:.2f} m')
    axes[1, 0].set_xlabel('x [m]')
    axes[1, 0].set_ylabel('z [m]')
    axes[1, 0].set_aspect('equal')
    i = int(np.argmin(np.abs(x - rig.box[0] / 2)))
    axes[1, 1].pcolormesh(y, z, margin[i, :, :].T, **style)
    axes[1, 1].set_title(f'x = {x[i]:.2f} m')
    axes[1, 1].set_xlabel('y [m]')
    axes[1, 1].set_ylabel('z [m]')
    axes[1, 1].set_aspect('equal')
    axes[1, 2].plot(100 * feasible.mean(axis=(0, 1)), z)
    axes[1, 2].set_xlabel('feasible share of the slice [%]')
    axes[1, 2].set_ylabel('z [m]')
    axes[1, 2].grid(True, alpha=0.3)
    fig.colorbar(shown, ax=axes[0].tolist(), label='tension margin [N] (blue: feasible)')
    fig.suptitle(f'wrench-feasible workspace: {title}')
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ccpr_workspace``; returns the process exit code."""
    args = _parser().parse_args(argv)
    try:
        rig = _rig(args)
        dist = workspace.parse_disturbance(args.disturbance, rig)
        x, y, z = workspace.grid_axes(rig, args.resolution)
        if args.dask:
            from ccpr_ros.core.studies.cluster import parse_dask
            parse_dask(args.dask)
        out = output_dir(args.out)
    except CcprError as exc:
        print(f'ccpr_workspace: error: {exc}', file=sys.stderr)
        return 2
    title = (f'{rig.carrier_mass:g} kg, tensions in [{rig.rope.tension_min:g}, '
             f'{rig.rope.tension_max:g}] N, {dist.description}')
    print(f'{x.size} x {y.size} x {z.size} = {x.size * y.size * z.size:,} points at '
          f'{args.resolution:g} m; {title}')
    try:
        with contextlib.ExitStack() as stack:
            client = None
            if args.dask:
                from ccpr_ros.core.studies.cluster import dask_client
                client = stack.enter_context(dask_client(args.dask))
            start = time.perf_counter()
            feasible, margin = workspace.feasibility_map(rig, x, y, z, dist, client)
            elapsed = time.perf_counter() - start
        print(f'mapped in {elapsed:.2f} s: {100 * feasible.mean():.1f} % of the box is '
              'wrench-feasible')
        _write(args, out, rig, x, y, z, feasible, margin, dist, title)
    except CcprError as exc:
        print(f'ccpr_workspace: error: {exc}', file=sys.stderr)
        return 1
    return 0


def _write(args, out, rig, x, y, z, feasible, margin, dist, title) -> None:
    try:
        np.savez_compressed(out / 'workspace.npz', x=x, y=y, z=z, feasible=feasible,
                            margin=margin, disturbance_forces=dist.forces,
                            tension_min=rig.rope.tension_min, tension_max=rig.rope.tension_max,
                            carrier_mass=rig.carrier_mass)
        written = [out / 'workspace.npz']
        if not args.no_figures:
            written.append(save_slices(out / 'workspace_slices.png', x, y, z, feasible, margin,
                                       rig, title))
        if args.cloud != 'none':
            keep = workspace.surface(feasible) if args.cloud == 'surface' else feasible
            i, j, k = np.nonzero(keep)
            points = np.column_stack([x[i], y[j], z[k]])
            written.append(write_pcd(out / 'workspace.pcd', points, margin[i, j, k]))
            written.append(write_cloud_bag(out / 'workspace_cloud', points, margin[i, j, k],
                                           rig.world_frame))
            print(f'point cloud: {len(points):,} points ({args.cloud})')
    except OSError as exc:
        raise OutputError(f'cannot write to {out}: {exc.strerror or exc}') from None
    print('wrote ' + ', '.join(str(p) for p in written))


if __name__ == '__main__':
    sys.exit(main())
