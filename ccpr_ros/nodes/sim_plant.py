# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""sim_plant: ``motor_commands`` -> simulated rig -> ``joint_states`` and ground truth.

A drop-in replacement for can_driver (same topics, QoS and services: one
:class:`~ccpr_ros.ros.plant_face.PlantFace`, also taking ``disturbance``). The plant model is
``plant.model`` (``elastic`` by default, ``paper`` selectable;
:func:`~ccpr_ros.core.model.plants.make_plant`), integrated with its fixed RK4 step, one control
period per tick with the last valid voltages held (ZOH). It starts at rest in static
equilibrium at ``initial_position`` and, until the first command arrives, holds the equilibrium
voltages (like a brake), so nothing moves before a controller is up.

Clocking (parameters of the ``sim_plant`` section):

* default: a loop thread of its own wakes on an absolute grid of control periods (a sleep to
  each deadline, not an executor timer: rclpy timers on a loaded 2-core host fired at 85-94 % of
  500 Hz); stamps are ROS time, that of the grid point a state was stepped to (not the instant
  it goes out: a late wake-up must not put 2 ms of physics a fraction of a millisecond after
  the previous state, which pd_controller refuses as a winch turning too fast). The executor
  thread only handles the inputs (commands,
  services, parameters) and swaps in the new voltages; the loop thread owns the plant. A late
  wake-up steps every period that has come due (up to 10, with the last voltages held, as a
  late controller would leave them) and publishes once, so simulated time keeps up with the
  wall; beyond 10 periods behind, time slips (counted in diagnostics).
* ``real_time_factor`` != 1: the loop runs every ``period / real_time_factor`` and ``/clock``
  is published from the plant time; run the other nodes with ``use_sim_time:=true``.
* ``lockstep: true``: the plant advances one control period for each valid ``motor_commands``
  message that answers its latest ``joint_states`` (command stamp >= state stamp; pd_controller
  stamps each command with the state it answers) and publishes ``/clock``: as fast as the loop
  goes, and every control period gets exactly one command. A lost sample is recovered by
  re-publishing the state after ``command_timeout / 4`` of wall time. The watchdog then waits
  ``lockstep_timeout`` of wall time: a live controller may wait that long (up to
  ``pd_controller.setpoint_wait``) for the reference of the same instant on a loaded host.

Safety: every command and every state goes through the safety supervisor
(:class:`~ccpr_ros.core.safety.supervisor.SafetySupervisor`, with
:class:`~ccpr_ros.ros.supervision.SupervisorAdapter` for the graph), the last stage before the
motors, as in can_driver:

* a command is applied only if it is well formed (names, lengths, finite), answers a state this
  plant published within ``command_timeout`` (its stamp; a stamp in the future or unknown is
  refused) and comes from ``command_source`` alone (another publisher on ``motor_commands``
  trips a controlled stop);
* each tick the carrier is checked against the safety envelope with braking distance, the speed
  limit, the rope tensions and slack time (``safety.*``), and the state against NaN and any
  physical range (then the plant restores the carrier at rest at its last valid position and
  brakes the winches);
* no valid command for ``command_timeout`` (lockstep: ``lockstep_timeout`` of wall time) while
  states go out trips the watchdog;
* a trip latches, brings the carrier to rest at ``safety.braking_deceleration`` under the
  supervisor's own PD and holds it; ``~/reset_faults`` clears it (refused while a foreign
  publisher remains), and commands blend in over ``safety.enable_ramp``;
* ``~/enable`` false applies the winch brakes (the model's winches are held, as a disabled drive
  with its brake); true blends commands in from a hold;
* ``disturbance`` forces above ``safety.max_disturbance`` are refused, naming the limit.

``safety_state`` tells the graph what the supervisor lets through.
"""

from __future__ import annotations

import time
from typing import Any

from builtin_interfaces.msg import Time
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ccpr_ros.ros import conversions, diagnostics, params
from ccpr_ros.core.safety import checks, supervisor as safety
from ccpr_ros.core.model.disturbance import disturbance_from_rig
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.rig.loop_monitor import LoopMonitor
from ccpr_ros.ros.node_settings import sim_plant_settings
from ccpr_ros.core.model.plants import make_plant, warm_up
from ccpr_ros.core.model.readout import cable_readout, rope_tensions
from ccpr_ros.nodes.common import LoopThread, run
from ccpr_ros.ros.plant_face import PlantFace

NAME = 'sim_plant'
_MAX_CATCH_UP = 10  # control periods a late tick may step at once; beyond, simulated time slips
_WAIT_REPORTED = 0.25  # [s] lockstep: a wait for a command this long is a stall worth a WARN


class _TotalForce:
    """Configured disturbance plus the force from the ``disturbance`` topic (held)."""

    def __init__(self, configured, extra: np.ndarray) -> None:
        self._configured = configured
        self._extra = extra

    def __call__(self, t):
        return self._configured.force(t) + self._extra


class SimPlantNode(Node):
    """Integrate the chosen plant model in real time (or faster) and publish its state."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NAME, **kwargs)
        self._rig = params.declare_rig(self)
        self._settings = sim_plant_settings(params.declare_node_settings(self, NAME), self._rig)
        # run() applies it, except in lockstep: a FIFO lockstep loop never sleeps long and would
        # starve the nodes it waits for
        self.realtime_priority = 0 if self._settings.lockstep else self._settings.realtime_priority
        rig, settings = self._rig, self._settings
        self._model = rig.plant.model
        self._period = rig.control.period
        self._plant = make_plant(self._model, rig)
        warm_up(self._model, rig)  # load the kernels now, not in the first control tick
        self._u = self._plant.reset(settings.initial_position, hold_voltage=True)
        self._state = self._plant.state
        self._wind = disturbance_from_rig(rig)
        self._extra_force = np.zeros(3)
        self._force = self._wind
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_step = time.monotonic()
        self._last_command_wall = -np.inf  # [s] monotonic time of the last valid command
        self._longest_wait = 0.0  # [s] lockstep: longest wait for a command, this window
        self._valid_position = self._state.position.copy()  # last state that passed the checks
        self._commands = 0
        self._delays: list[float] = []  # [s] joint_states -> motor_commands, this window
        self._published_stamp = 0  # [ns] stamp of the last joint_states
        self._late_answers = 0  # lockstep: commands answering an older state (not stepped)
        self._monitor = LoopMonitor(self._period / settings.real_time_factor)
        self._wall_start = time.monotonic()
        self._ticks_done = 0  # control periods stepped since _wall_start (real-time loop)
        self._on_grid = False  # real-time loop running: states are stamped at their grid point
        self._ros_offset = 0  # [ns] ROS time minus monotonic time, while on the grid
        self._overruns = 0  # periods skipped because the host fell more than _MAX_CATCH_UP behind

        self._supervisor = safety.SafetySupervisor(rig, self._watchdog_timeout()[1])
        # the plant's carrier on the state topics and tf, the supervisor on safety_state
        self._face = PlantFace(
            self, rig, self._supervisor, command_source=settings.command_source,
            command_timeout=settings.command_timeout, on_command=self._on_command,
            enable=self._enable, reset_faults=self._reset_faults,
            cable_readout=self._cable_readout, statuses=self._statuses,
            markers_period=1.0 / settings.markers_rate_hz, on_markers=self._publish_markers,
            tf_rate_hz=settings.tf_rate_hz, clock=settings.publish_clock,
            hardware_id=f'{self._model} plant model')
        self._face.subscribe_disturbance(self._on_disturbance)
        self._safety, self._gate = self._face.safety, self._face.gate
        self._diagnostics = self._face.diagnostics
        if not settings.start_enabled:
            self._supervisor.set_enabled(False, 0.0)
        self._loop: LoopThread | None = None
        if settings.lockstep:
            self._timer = self.create_timer(settings.command_timeout / 4.0, self._on_kick,
                                            clock=self._steady)
        else:
            # The deadlines are _on_tick's own grid, so that a wake-up a little late still finds
            # exactly one period due (a grid of its own would make late/early pairs step 2, 0).
            period = self._monitor_period()
            self._loop = LoopThread(
                self, 'sim_plant loop', period, self._on_tick,
                deadline=lambda: self._wall_start + (self._ticks_done + 1) * period)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f'{self._model} plant at {settings.initial_position.tolist()}, '
            f"{'lockstep' if settings.lockstep else f'real time x{settings.real_time_factor}'}"
            f"{', publishing /clock' if self._face.publishes_clock else ''}, "
            f"{'enabled' if settings.start_enabled else 'disabled'}")
        self._publish_state()
        if self._loop is not None:
            self._wall_start, self._ticks_done = time.monotonic(), 0
            self._ros_offset = min(self._clock_offset() for _ in range(5))
            self._on_grid = True
            self._loop.start()

    # -- inputs --------------------------------------------------------------------------------

    def _on_command(self, data: bytes) -> None:
        command = self._face.read_command(data)
        if command is None:
            return
        msg, u = command
        stamp = conversions.nanoseconds(msg.header.stamp)
        with self._safety.lock:
            if not self._face.admits(stamp):
                return
            self._u = u
            self._supervisor.command_applied(self._plant.time)
        self._last_command_wall = time.monotonic()
        self._commands += 1
        # The command carries the stamp of the joint_states it answers: the loop's round trip.
        delay = self.get_clock().now().nanoseconds - stamp
        if not self._face.publishes_clock and 0 <= delay < 10**9:
            self._delays.append(delay * 1e-9)
        if self._settings.lockstep:
            # One step per state: a second answer to the same (re-sent) state must not advance
            # the plant again. The controller stamps its command with the state it answers.
            if stamp >= self._published_stamp:
                self._advance()
            else:
                self._late_answers += 1

    def _on_disturbance(self, force: np.ndarray) -> None:
        """A force from the ``disturbance`` topic, within the limit (the face checked it)."""
        self._extra_force = force
        self._force = self._wind if not np.any(force) else _TotalForce(self._wind, force)

    def _enable(self, on: bool) -> tuple[bool, str]:
        """``~/enable`` (under the lock): the winch brakes off (true) or on."""
        return self._supervisor.set_enabled(on, self._plant.time)

    def _reset_faults(self, blocked: str | None) -> tuple[bool, str]:
        """``~/reset_faults`` (under the lock), refused while ``blocked`` says why."""
        return self._supervisor.reset(self._plant.time, blocked)

    # -- stepping ------------------------------------------------------------------------------

    def _watchdog_timeout(self) -> tuple[str, float]:
        settings = self._settings
        if settings.lockstep:
            return 'lockstep_timeout', settings.lockstep_timeout
        return 'command_timeout', settings.command_timeout

    def _on_tick(self) -> None:
        # Physics does not wait for a late wake-up: step every period that has come due (the
        # voltage held over them, as a late controller would leave it), then publish once.
        due = int((time.monotonic() - self._wall_start) * self._settings.real_time_factor
                  / self._period) - self._ticks_done
        if due > _MAX_CATCH_UP:
            self._overruns += due - _MAX_CATCH_UP
            self._ticks_done += due - _MAX_CATCH_UP
            due = _MAX_CATCH_UP
        if due >= 1:
            if time.monotonic() - self._last_step > self._settings.command_timeout / 2.0:
                # This plant did not run (stopped, starved): the states it sent before could not
                # be answered in time; the watchdog starts afresh rather than blame the controller.
                with self._safety.lock:
                    self._supervisor.plant_resumed()
            self._ticks_done += due
            self._advance(due)

    def _on_kick(self) -> None:
        """Lockstep only: recover a lost sample, or step on when the controller is gone."""
        waited = time.monotonic() - self._last_step
        if waited < self._settings.command_timeout / 4.0:
            return
        self._longest_wait = max(self._longest_wait, waited)
        with self._safety.lock:
            self._check()
            # Step on (the stop plays out, the clock goes on) only while no controller answers:
            # once one is back, every step is again one answer to one state.
            silent = time.monotonic() - self._last_command_wall > self._watchdog_timeout()[1]
            controller_gone = silent and any(t.cause == safety.WATCHDOG
                                             for t in self._supervisor.trips)
        self._safety.after_tick()
        if controller_gone:
            self._advance()  # the supervisor's stop plays out, and the graph's clock goes on
        else:
            self._publish_state()

    def _check(self) -> None:
        """The supervisor's checks on the current state (hold the lock)."""
        state = self._state
        self._supervisor.check(state.t, state.theta, state.position, state.velocity,
                               rope_tensions(state, self._model), state.slack,
                               wall=time.monotonic())

    def _advance(self, periods: int = 1) -> None:
        plant, sup = self._plant, self._supervisor
        with self._safety.lock:
            self._check()
            state = self._state
            u = sup.output(plant.time, self._u, state.theta, state.theta_dot,
                           hold=plant.hold_voltage)
            plant.locked = sup.brakes
        state = plant.step(u, periods * self._period, self._force)
        problem = checks.state_problem(state.theta, state.theta_dot, state.position,
                                       state.velocity, self._rig)
        if problem is not None:
            # The numbers ran away (a force no rig survives, an integrator blow-up): put the
            # carrier back at rest where it last was valid, brakes on, and latch the fault.
            plant.restore(self._valid_position)
            plant.locked = True
            state = plant.state
            with self._safety.lock:
                sup.trip(safety.STATE, f'{problem}; the carrier was put back at rest at its '
                         f'last valid position {np.round(self._valid_position, 4).tolist()} m',
                         plant.time, controlled=False)
        else:
            self._valid_position = state.position.copy()
        self._state = state
        self._last_step = time.monotonic()
        self._monitor.tick(self._last_step)
        self._publish_state()
        self._safety.after_tick()

    # -- outputs --------------------------------------------------------------------------------

    def _stamp(self):
        if self._face.publishes_clock:
            return conversions.time_msg(self._plant.time)
        if not self._on_grid:
            return self.get_clock().now().to_msg()
        # Real time: the instant of the grid point the state was stepped to, in ROS time, not
        # the instant it goes out. A late wake-up steps the periods due and publishes at once,
        # so a publish-time stamp put 2 ms of physics 0.2 ms after the previous state, and
        # pd_controller's jump check refused it as a winch turning too fast (seen on a loaded
        # host: 'winch 2 jumped -0.0097 rad in 0.0002 s', then a watchdog trip). Preemption
        # between the two clock reads only raises the offset, so its least value is kept
        # (that also follows a system clock that slews or steps back; one that steps forward
        # leaves the stamps behind ROS time, which only makes them look older).
        self._ros_offset = min(self._ros_offset, self._clock_offset())
        grid = self._wall_start + self._ticks_done * self._period
        ns = self._ros_offset + int(round(grid * 1e9))
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def _clock_offset(self) -> int:
        """ROS time minus monotonic time [ns], from one pair of reads."""
        mono = time.monotonic_ns()
        return self.get_clock().now().nanoseconds - mono

    def _publish_state(self) -> None:
        state = self._state
        stamp = self._stamp()
        self._published_stamp = conversions.nanoseconds(stamp)
        with self._safety.lock:
            self._gate.published(self._published_stamp)
            self._supervisor.state_published(time.monotonic())
        self._face.publish_state(stamp, state.theta, state.theta_dot, state.winch_torque,
                                 state.position, state)

    def _cable_readout(self, state):
        return cable_readout(state, self._rig, self._model)

    def _publish_markers(self) -> None:
        _, _, tensions = cable_readout(self._state, self._rig, self._model)
        self._face.publish_markers(self._state.position, tensions, self._stamp())

    def _on_set_parameters(self, parameters):
        try:
            params.live_rig_update(self._rig, parameters)
        except ConfigError as exc:
            return params.refuse(str(exc))
        # Gains and limits concern the controller and planner; the plant keeps its rig.
        return params.accept()

    def destroy_node(self) -> None:
        """Stop the loop thread before the publishers go."""
        if self._loop is not None:
            self._loop.stop()
        super().destroy_node()

    def _statuses(self):
        if self._loop is not None and self._loop.error:
            yield 'simulation loop', diagnostics.ERROR, f'died: {self._loop.error}', {}
            return
        stats = self._monitor.take()
        wall = time.monotonic() - self._wall_start
        values = diagnostics.loop_values(stats, 1.0 / self._monitor_period())
        values.update({
            'plant model': self._model, 'plant time [s]': self._plant.time,
            'real time factor (achieved)': self._plant.time / wall if wall > 0.0 else 0.0,
            'valid commands': self._commands, 'applied u [V]': self._plant.voltage,
            'answers to an older state (lockstep)': self._late_answers,
            'skipped periods (host too slow)': self._overruns,
            'carrier [m]': self._state.position, 'slack ropes': int(np.sum(self._state.slack)),
            'extra force [N]': self._extra_force})
        if self._delays:
            values['loop round trip mean [s]'] = float(np.mean(self._delays))
            values['loop round trip max [s]'] = float(np.max(self._delays))
            self._delays = []
        level, message = diagnostics.OK, f'{self._model} plant'
        if self._longest_wait > _WAIT_REPORTED:
            level = diagnostics.WARN
            message += (f'; waited up to {self._longest_wait:.2f} s for motor_commands (lockstep: '
                        f'the controller or its reference stalled)')
        self._longest_wait = 0.0
        yield 'simulation', level, message, values
        with self._safety.lock:
            supervision = list(self._safety.statuses())
        yield from supervision
        if np.any(self._state.slack):
            yield ('ropes', diagnostics.WARN,
                   f'slack: {[c for c, s in zip(self._rig.cables, self._state.slack) if s]}', {})
        else:
            yield 'ropes', diagnostics.OK, 'taut', {}

    def _monitor_period(self) -> float:
        return self._period / self._settings.real_time_factor


def main(args: list[str] | None = None) -> int:
    """Console script ``sim_plant``."""
    return run(NAME, SimPlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
