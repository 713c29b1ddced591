# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Opening the CAN bus, and who sent each frame: ``udp_multicast`` on loopback only.

:func:`open_bus` is the one way the master, ``ccpr_drive_emulator`` and ``sim_can`` open a
configured bus. On SocketCAN it checks that the interface exists and is up. On python-can's
``udp_multicast`` (CAN between processes of one host without vcan) it opens a
:class:`LoopbackMulticastBus` instead of python-can's own, which joins the group on the default
route's interface (eth0: the LAN), binds to every address and only limits the hop count of what
it sends, so that any host on the LAN could send frames to the drives. Here:

* the group is joined on ``lo`` only (``IP_ADD_MEMBERSHIP`` with the interface 127.0.0.1),
  the receiving socket is bound to the group address and to the device ``lo``
  (``SO_BINDTODEVICE``, where permitted) and takes no group joined by other sockets
  (``IP_MULTICAST_ALL`` 0): ``/proc/net/igmp`` lists the group on ``lo`` only;
* frames go out of a socket of their own, bound to 127.0.0.1, sending on ``lo`` only
  (``IP_MULTICAST_IF`` 127.0.0.1) with a hop limit (TTL) of 0: the kernel delivers them to
  this host's members and never transmits them;
* a datagram from any address but a loopback one is refused (counted in
  :attr:`LoopbackMulticastBus.refused`, never handed on);
* each bus sends from its own port, so every frame names its sender (``127.0.0.1:PORT``,
  :attr:`LoopbackMulticastBus.last_sender`); the bus's own frames, which multicast loops
  back, are dropped (as SocketCAN does without ``receive_own_messages``), so the master can
  tell a frame of another process with one of its own identifiers (RPDO, SYNC, NMT) from an
  echo (:func:`frame_origin`, :class:`.frames.FrameDecoder`).

The emulated drives' bus (``ccpr_drive_emulator``) can also follow one master
(:meth:`LoopbackMulticastBus.follow_one_master`): the first sender of a master's frame (NMT,
SYNC, RPDO, SDO request, the master's heartbeat) is the drives' master; the same frames from any
other sender are dropped and named once in the log, until the master has stopped every node
(its clean shutdown) or has been silent for ``release_after`` seconds (a driver that died). Real drives cannot do this (CAN frames
carry no sender); on this bus it keeps a second process from driving the emulated rig.

IPv6 groups are refused: this kernel, like most, has no IPv6 multicast route on ``lo`` (a send
fails with "network is unreachable"), and the alternative, the LAN, is what must not be used.
"""

from __future__ import annotations

import ipaddress
import logging
from pathlib import Path
import socket
import struct
import time

import can
from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus, UdpMulticastBus
from can.interfaces.udp_multicast.utils import is_msgpack_installed, unpack_message

from ccpr_ros.core.drives.settings import CanSettings
from ccpr_ros.core.rig.errors import DriveError

logger = logging.getLogger(__name__)

DEFAULT_PORT = 43113  # python-can's udp_multicast port
LOOPBACK_V4 = '127.0.0.1'
IP_MULTICAST_ALL = getattr(socket, 'IP_MULTICAST_ALL', 49)  # linux/in.h
SO_TIMESTAMPNS = 35  # as python-can's udp_multicast
#: :func:`frame_origin` of a bus that hands its own frames back without saying whose they are
ECHOES = 'echoes'


def parse_udp_channel(channel: str) -> tuple[str, int]:
    """``GROUP`` or ``GROUP:PORT`` -> (IPv4 multicast group, UDP port).

    :raises DriveError: naming the channel and what is valid.
    """
    group, sep, port_text = channel.rpartition(':')
    if not sep or group.count(':'):  # no port, or an IPv6 address
        group, port_text = channel, ''
    try:
        address = ipaddress.ip_address(group)
    except ValueError:
        raise DriveError(f'can.channel {channel!r} is not a multicast group: udp_multicast takes '
                         f'an IPv4 group in 224.0.0.0/4, optionally with a port, e.g. '
                         f'239.74.163.2:{DEFAULT_PORT}') from None
    if address.version == 6:
        raise DriveError(f'can.channel {channel!r} is an IPv6 group: udp_multicast is kept on '
                         f'loopback only, and lo has no IPv6 multicast route (sending fails); '
                         f'use an IPv4 group in 224.0.0.0/4, e.g. 239.74.163.2:{DEFAULT_PORT}')
    if not address.is_multicast:
        raise DriveError(f'can.channel {channel!r}: {group} is not a multicast address '
                         f'(224.0.0.0/4); e.g. 239.74.163.2:{DEFAULT_PORT}')
    if not port_text:
        return group, DEFAULT_PORT
    if not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise DriveError(f'can.channel {channel!r}: port {port_text!r} is not in 1..65535')
    return group, int(port_text)


def _close_on_error(sock: socket.socket, what: str, error: OSError) -> can.CanInitializationError:
    sock.close()
    return can.CanInitializationError(f'{what}: {error}')


class _LoopbackSockets(GeneralPurposeUdpMulticastBus):
    """python-can's socket pair handler, configured for loopback only (module docstring)."""

    def __init__(self, group: str, port: int) -> None:
        self.bound_to_lo = False
        super().__init__(group, port, hop_limit=0)
        self._tx = self._send_socket()
        self.own_address = self._tx.getsockname()[:2]

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        if address_family != socket.AF_INET:
            raise can.CanInitializationError('udp_multicast on loopback takes IPv4 groups only')
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            try:  # only what arrives on lo (unprivileged since Linux 5.7)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_BINDTODEVICE, b'lo')
                self.bound_to_lo = True
            except PermissionError:
                logger.info('udp_multicast: SO_BINDTODEVICE lo not permitted; the group is '
                            'joined on lo only and other senders are refused by address')
            sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.timestamp_nanosecond = True
            sock.bind((self.group, self.port))  # the group's datagrams only, no unicast
            request = socket.inet_aton(self.group) + socket.inet_aton(LOOPBACK_V4)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, request)
        except OSError as error:
            raise _close_on_error(sock, f'cannot join {self.group}:{self.port} on lo',
                                  error) from error
        return sock

    def _send_socket(self) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                            socket.inet_aton(LOOPBACK_V4))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack('@I', 0))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sock.bind((LOOPBACK_V4, 0))  # a port of its own: the frames name their sender
        except OSError as error:
            self._socket.close()
            raise _close_on_error(sock, 'cannot open the loopback send socket',
                                  error) from error
        return sock

    def send(self, data: bytes, timeout: float | None = None) -> None:
        """Send one datagram to the group, on lo (the only destination there is)."""
        if timeout != self._last_send_timeout:
            self._last_send_timeout = timeout
            self._tx.settimeout(timeout)
        try:
            if self._tx.sendto(data, (self.group, self.port)) < len(data):
                raise TimeoutError()
        except TimeoutError:
            raise can.CanTimeoutError() from None
        except OSError as error:
            raise can.CanOperationError(f'failed to send via socket: {error}') from error

    def shutdown(self) -> None:
        """Close both sockets."""
        super().shutdown()
        try:
            self._tx.close()
        except OSError as error:
            logger.error('could not close the send socket: %s', error)


class LoopbackMulticastBus(UdpMulticastBus):
    """python-can's ``udp_multicast`` bus (same wire format) kept on loopback (module
    docstring), its own echoes dropped and every other frame's sender named.

    :param channel: an IPv4 multicast group.
    :param port: the UDP port.
    """

    def __init__(self, channel: str, port: int = DEFAULT_PORT, fd: bool = False,
                 **kwargs) -> None:
        is_msgpack_installed()
        # not UdpMulticastBus.__init__: it would join the group on the LAN first
        can.BusABC.__init__(self, channel, **kwargs)
        self._multicast = _LoopbackSockets(channel, port)
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self.own_address: tuple[str, int] = self._multicast.own_address
        self.last_sender: str | None = None  # 'IP:PORT' of the last frame handed on
        self.own_echoes = 0  # own frames looped back (dropped)
        self.refused = 0  # datagrams from a non-loopback address (dropped)
        self.refused_from: str | None = None
        self._drive_ids: frozenset[int] | None = None  # follow_one_master: the drives here
        self._release_after = 0.0
        self.master: tuple[str, int] | None = None  # follow_one_master: the drives' master
        self._master_seen = 0.0
        self.ignored: dict[str, int] = {}  # follow_one_master: sender -> master frames dropped

    def follow_one_master(self, drive_ids, release_after: float = 3.0) -> None:
        """Hand on master frames (NMT, SYNC, RPDO, SDO request, a heartbeat not of
        ``drive_ids``) from one sender only: the first one, until it has been silent for
        ``release_after`` seconds of wall time (module docstring)."""
        self._drive_ids = frozenset(int(n) for n in drive_ids)
        self._release_after = float(release_after)

    def _from_a_master(self, can_id: int) -> bool:
        base = can_id & 0x780
        return (can_id in (0x000, 0x080) or base in (0x200, 0x300, 0x400, 0x500)
                or 0x600 < can_id < 0x680
                or (0x700 < can_id < 0x780 and can_id - 0x700 not in self._drive_ids))

    def _follows(self, address: tuple[str, int], msg: can.Message) -> bool:
        """follow_one_master: whether a frame of ``address`` is handed on."""
        can_id = msg.arbitration_id
        if self._drive_ids is None or not self._from_a_master(can_id):
            return True
        now = time.monotonic()
        if self.master is None or now - self._master_seen > self._release_after:
            if self.master != address:
                logger.info('udp_multicast: the drives follow the master at %s:%d', *address)
            self.master = address
        if address == self.master:
            self._master_seen = now
            if can_id == 0x000 and bytes(msg.data[:2]) == b'\x02\x00':
                self.master = None  # NMT stop of all nodes: the master's clean shutdown
            return True
        who = f'{address[0]}:{address[1]}'
        if who not in self.ignored:
            logger.error('udp_multicast: ignoring 0x%03X and every master frame from %s: the '
                         'drives follow their master at %s:%d', can_id, who, *self.master)
        self.ignored[who] = self.ignored.get(who, 0) + 1
        return False

    @property
    def bound_to_lo(self) -> bool:
        """Whether the receiving socket is bound to the device ``lo``."""
        return self._multicast.bound_to_lo

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            result = self._multicast.recv(left)
            if not result:
                return None, False
            data, sender, timestamp = result
            address = tuple(sender[:2])
            if address == self.own_address:
                self.own_echoes += 1
            elif not address[0].startswith('127.'):  # IPv4 only: 127.0.0.0/8 is loopback
                self.refused += 1
                if self.refused_from != address[0]:
                    logger.error('udp_multicast: refused a datagram from %s: loopback only',
                                 address[0])
                self.refused_from = address[0]
            else:
                try:
                    msg = unpack_message(data, replace={'timestamp': timestamp}, check=True)
                except Exception as exc:
                    raise can.CanOperationError(f'could not unpack a frame from '
                                                f'{address[0]}:{address[1]}: {exc}') from exc
                if msg.is_fd and self._can_protocol is not can.CanProtocol.CAN_FD:
                    continue
                if not self._follows(address, msg):
                    continue
                self.last_sender = f'{address[0]}:{address[1]}'
                return msg, False


def frame_origin(bus: can.BusABC) -> str | None:
    """Who sent the frame ``bus.recv`` returned last: ``'IP:PORT'`` on a
    :class:`LoopbackMulticastBus` (its own frames never come back), :data:`ECHOES` on a bus
    that hands its own frames back unmarked (python-can's plain udp_multicast, a virtual bus
    with ``receive_own_messages``), else ``None`` (another node: the bus does not echo)."""
    if isinstance(bus, LoopbackMulticastBus):
        return bus.last_sender
    if isinstance(bus, UdpMulticastBus) or getattr(bus, 'receive_own_messages', False):
        return ECHOES
    return None


def multicast_devices(group: str, igmp: Path = Path('/proc/net/igmp')) -> set[str]:
    """The network devices on which this host has joined the IPv4 ``group`` (``/proc/net/igmp``:
    a device line, then one line per group in host-order hex)."""
    want = f'{struct.unpack("<I", socket.inet_aton(group))[0]:08X}'
    devices, device = set(), None
    for line in igmp.read_text().splitlines()[1:]:
        if not line.startswith(('\t', ' ')):
            device = line.split()[1]
        elif line.split()[0].upper() == want:
            devices.add(device)
    return devices


def open_bus(settings: CanSettings) -> can.BusABC:
    """Open the configured python-can bus, saying clearly what is wrong if it cannot be used.

    ``udp_multicast`` opens a :class:`LoopbackMulticastBus` (``GROUP:PORT`` as the channel
    picks a port, so that two rigs on one host do not hear each other).

    :raises DriveError: if the interface is missing, down or cannot be opened.
    """
    ch, rate = settings.channel, settings.bitrate
    up_hint = f'sudo ip link set {ch} up type can bitrate {rate}'
    if settings.interface == 'socketcan':
        sysfs = Path('/sys/class/net') / ch
        if not sysfs.exists():
            raise DriveError(f'CAN interface {ch!r} does not exist (ip link show {ch}): plug in '
                             f'the adapter or load its kernel module, then run: {up_hint}')
        try:
            flags = int((sysfs / 'flags').read_text().strip(), 16)
        except (OSError, ValueError):
            flags = 1
        if not flags & 0x1:  # IFF_UP
            raise DriveError(f'CAN interface {ch!r} is down: run {up_hint}')
    try:
        if settings.interface == 'udp_multicast':
            group, port = parse_udp_channel(ch)
            return LoopbackMulticastBus(group, port)
        return can.Bus(interface=settings.interface, channel=ch, bitrate=rate)
    except (can.CanError, OSError, ImportError, ValueError, NotImplementedError) as exc:
        hint = f'; run {up_hint}' if settings.interface == 'socketcan' else ''
        raise DriveError(f'cannot open CAN interface {settings.interface!r} channel {ch!r}: '
                         f'{exc}{hint}') from exc


__all__ = ['ECHOES', 'LoopbackMulticastBus', 'frame_origin', 'multicast_devices', 'open_bus',
           'parse_udp_channel']
