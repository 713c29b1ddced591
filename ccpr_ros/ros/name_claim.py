# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""One name, one node: a starting node takes its fully-qualified name or refuses to start.

Two plants or two controllers under one name would each take the other graph's messages, so
every ccpr node claims its name before it is built (:func:`claim_name`, called by
``ccpr_ros.nodes.common.run`` and by ``ccpr_bringup --single-process``). Two looks: a claim
on this host (an abstract Unix socket per domain and name, instant and certain), then DDS
discovery (nodes on other hosts, or not of this package) for :func:`discovery_wait` seconds.

The name is resolved as the node's will be, by a probe node of the same name built with the
process's global ROS arguments: ``-r __node:=`` and ``-r __ns:=`` (which ``ros2 run`` and
``launch_ros`` pass) apply to it as they will to the node. The hidden node that keeps the DDS
participant up between the probe and the node is built *without* the global arguments: a
global ``__node`` remap would give it the node's name too, and the probe would find it as a
twin of itself.
"""

from __future__ import annotations

import errno
import hashlib
import os
import socket
import struct
import time

import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter

from ccpr_ros.core.rig.errors import CcprError

#: [s] how long a starting node looks through DDS discovery for a node of its own name when the
#: graph can reach other hosts. Measured on localhost (Fast DDS): a running node shows up in a
#: new process's graph 0.06-3.0 s after it starts looking, spread evenly, as every participant
#: announces itself again every 3 s; hence 3.5 s. ``CCPR_DISCOVERY_WAIT`` [s] overrides it.
REMOTE_DISCOVERY_WAIT = 3.5
DISCOVERY_WAIT_ENV = 'CCPR_DISCOVERY_WAIT'
#: prefix of the hidden node's name (a leading underscore hides it from ``ros2 node list``)
HIDDEN_PREFIX = '_ccpr_start_'
_claims: list[socket.socket] = []  # held for the life of the process
_probes: list[Node] = []  # hidden nodes of claim_name


def discovery_wait() -> float:
    """[s] how long :func:`claim_name` waits for DDS discovery.

    0 when discovery stays on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE`` LOCALHOST or OFF and
    no ``ROS_STATIC_PEERS``): every ccpr node that can join such a graph claims its name on this
    host, which answers at once and for certain. Else :data:`REMOTE_DISCOVERY_WAIT`.
    """
    text = os.environ.get(DISCOVERY_WAIT_ENV, '').strip()
    if text:
        try:
            wait = float(text)
        except ValueError:
            wait = -1.0
        if not 0.0 <= wait <= 60.0:
            raise CcprError(f'{DISCOVERY_WAIT_ENV} must be a number of seconds in [0, 60], '
                            f'got {text!r}')
        return wait
    reach = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip().upper()
    local = reach in ('LOCALHOST', 'OFF') or (not reach
                                              and os.environ.get('ROS_LOCALHOST_ONLY') == '1')
    remote_peers = os.environ.get('ROS_STATIC_PEERS', '').strip()
    return 0.0 if local and not remote_peers else REMOTE_DISCOVERY_WAIT


def _claim_on_host(domain: int, fqn: str) -> tuple[bool, int | None]:
    """Bind the abstract Unix socket of ``(domain, fqn)``: one per name and domain on this host
    (per network namespace), released by the kernel when the process ends however it ends, no
    file involved. Returns ``(claimed, pid of the holder if not)``."""
    key = f'ccpr_ros/domain{domain}{fqn}'
    if len(key) > 100:  # the kernel allows 107 bytes
        key = 'ccpr_ros/' + hashlib.sha256(key.encode()).hexdigest()
    address = '\0' + key
    claim = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        claim.bind(address)
        claim.listen(16)  # never accepted: a refused twin connects only to learn our pid
    except OSError as exc:
        claim.close()
        if exc.errno != errno.EADDRINUSE:
            raise
        return False, _holder_pid(address)
    _claims.append(claim)
    return True, None


def _holder_pid(address: str) -> int | None:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as peer:
        peer.setblocking(False)
        try:
            peer.connect(address)
            credentials = peer.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                          struct.calcsize('3i'))
        except OSError:  # its backlog is full, or it just went away
            return None
    return struct.unpack('3i', credentials)[0]


def claim_name(name: str, namespace: str | None = None, context=None) -> str | None:
    """Take the fully-qualified name the node ``name`` will have, unless another node has it.

    The name is resolved as the node's will be (``-r __ns:=``, ``-r __node:=`` apply) by a
    probe node of the same name that has no topics or services. Two looks: the host claim
    (:func:`_claim_on_host`, instant), then DDS discovery for :func:`discovery_wait` seconds.
    The probe is gone when this returns (the graph keys nodes by name: a probe destroyed next
    to the node would take the node's entry with it), but a hidden node, deaf to the global
    remaps, stays until :func:`drop_probes`, to be called once the node is built: destroying
    the last node of a context also destroys its DDS participant, which the node would then
    build and announce anew.

    :returns: ``None`` (the name is ours until the process ends), or why not: the message
        names the node and how to choose another namespace.
    """
    wait = discovery_wait()
    options = dict(context=context, enable_rosout=False, start_parameter_services=False,
                   parameter_overrides=[Parameter('use_sim_time', value=False),
                                        Parameter('start_type_description_service',
                                                  value=False)])
    probe = rclpy.create_node(name, namespace=namespace, **options)
    _probes.append(rclpy.create_node(f'{HIDDEN_PREFIX}{os.getpid()}_{len(_probes)}',
                                     use_global_arguments=False, **options))
    try:
        fqn = probe.get_fully_qualified_name()
        domain = probe.context.get_domain_id()
        claimed, holder = _claim_on_host(domain, fqn)
        if not claimed:
            where = f'pid {holder} on this host' if holder else 'on this host'
            return _name_taken(fqn, domain, where)
        me = (probe.get_name(), probe.get_namespace())
        deadline = time.monotonic() + wait
        # The probe itself is one of them.
        while probe.get_node_names_and_namespaces().count(me) < 2:
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)
        _claims.pop().close()
        return _name_taken(fqn, domain, 'found by DDS discovery')
    finally:
        probe.destroy_node()


def drop_probes() -> None:
    """Destroy what :func:`claim_name` left (a hidden node keeping the DDS participant)."""
    while _probes:
        _probes.pop().destroy_node()


def _name_taken(fqn: str, domain: int, where: str) -> str:
    return (f'a node named {fqn} is already running in ROS_DOMAIN_ID {domain} ({where}); '
            f'start this graph in another namespace (ccpr_bringup ... --namespace NAME, '
            f'ros2 launch ccpr_ros ccpr.launch.py namespace:=NAME) or this node with '
            f'--ros-args -r __ns:=/NAME')
