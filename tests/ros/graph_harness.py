# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""A lockstep sim graph with a client, for the module fixtures of the integration tests."""

from __future__ import annotations

import contextlib
from pathlib import Path
import sys
from typing import Iterator

import numpy as np

from ccpr_ros.tools.demo import Graph, GraphClient, ros_environment, write_params_file


@contextlib.contextmanager
def lockstep_graph(folder: Path, namespace: str, start: np.ndarray, bringup: bool,
                   client_name: str) -> Iterator[tuple[Graph, GraphClient]]:
    """The elastic sim graph in lockstep (every node on the graph's sim time,
    ``/<namespace>/clock``), the carrier at rest at
    ``start``; yields once the control loop is closed and the trajectory generator listens.
    ``bringup``: the graph as ``ccpr_bringup sim`` runs it, else one process per node (so a
    test can kill and restart one). The graph's log tail is printed if the body fails."""
    params = write_params_file(folder / 'params.yaml', {},
                               {'sim_plant': {'initial_position': start}})
    graph = Graph(namespace, params, 'elastic', ros_environment(), folder / 'logs',
                  bringup=bringup, lockstep=True)
    client = None
    try:
        graph.start()
        client = GraphClient(namespace, use_sim_time=True, name=client_name)
        client.watch_commands()
        client.spin_until(client.loop_closed, 120.0, 'closed loop', check=graph.failed)
        client.spin_until(lambda: client.goal_pub.get_subscription_count() > 0, 30.0,
                          'carrier_goal subscriber', check=graph.failed)
        yield graph, client
    except Exception:
        print(graph.log_tail(), file=sys.stderr)
        raise
    finally:
        if client is not None:
            client.close()
        graph.stop()
