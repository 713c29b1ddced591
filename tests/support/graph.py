# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""A lockstep sim graph with a client, for the module fixtures of the integration tests."""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
from pathlib import Path
import sys
from typing import Iterator

import numpy as np

from ccpr_ros.tools.graph_session import Graph, GraphClient, ros_environment, write_params_file


@contextlib.contextmanager
def lockstep_graph(folder: Path, namespace: str, start: np.ndarray, bringup: bool,
                   client_name: str) -> Iterator[tuple[Graph, GraphClient]]:
    """The elastic sim graph in lockstep (every node on the graph's sim time,
    ``/<namespace>/clock``), the carrier at rest at ``start``; yields once the control loop is
    closed, the controller tracks the reference and the trajectory generator listens.
    ``bringup``: the graph as ``ccpr_bringup sim`` runs it, else one process per node (so a
    test can kill and restart one). The graph's log tail is printed if the body fails."""
    with lockstep_graphs(folder, [namespace], start, bringup, client_name) as graphs:
        yield graphs[0]


@contextlib.contextmanager
def lockstep_graphs(folder: Path, namespaces: list[str], start: np.ndarray, bringup: bool,
                    client_name: str) -> Iterator[list[tuple[Graph, GraphClient]]]:
    """:func:`lockstep_graph` for each namespace, all started at once (in ``folder/<ns>``)."""
    graphs, clients = [], []
    try:
        for namespace in namespaces:
            params = write_params_file(folder / namespace / 'params.yaml', {},
                                       {'sim_plant': {'initial_position': start}})
            graphs.append(Graph(namespace, params, 'elastic', ros_environment(),
                                folder / namespace / 'logs', bringup=bringup, lockstep=True))
            graphs[-1].start()
        for graph, namespace in zip(graphs, namespaces):
            clients.append(GraphClient(namespace, use_sim_time=True, name=client_name))
            clients[-1].watch_commands()
            clients[-1].watch_controller()
        for graph, client in zip(graphs, clients):
            client.spin_until(client.loop_closed, 120.0, 'closed loop', check=graph.failed)
            client.spin_until(client.commands_heard, 30.0,
                              'the trajectory generator on carrier_goal', check=graph.failed)
            client.spin_until(client.controller_tracking, 30.0, 'pd_controller tracking',
                              check=graph.failed)
        yield list(zip(graphs, clients))
    except Exception:
        for graph in graphs:
            print(graph.log_tail(), file=sys.stderr)
        raise
    finally:
        for client in clients:
            client.close()
        # the graphs at once (each stops its nodes one after another)
        with concurrent.futures.ThreadPoolExecutor(max(len(graphs), 1)) as pool:
            for stopped in [pool.submit(graph.stop) for graph in graphs]:
                stopped.result()


@contextlib.contextmanager
def rogue_node(namespace: str):
    """A node of its own (another rclpy context) in ``namespace``: what another process on the
    graph would be. Destroyed on leaving."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(args=['--ros-args', '--disable-rosout-logs'], context=context)
    node = rclpy.create_node(f'rogue_{os.getpid()}', namespace=namespace, context=context,
                             start_parameter_services=False)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
