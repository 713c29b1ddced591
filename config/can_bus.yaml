# ccpr_ros: the CAN bus and the four motor drives (CANopen, CiA 402). Read by `can_driver`,
# `sim_can` and `ccpr_drive_emulator` as a ROS 2 parameter file (pass it after ccpr.yaml:
# `--params-file config/ccpr.yaml --params-file config/can_bus.yaml`). The rig itself (gear
# ratio, drum radius, motor model, control rate, workspace) comes from ccpr.yaml only.
# Device units (encoder counts, per-mille torque) exist only behind these scale factors.
/**:
  ros__parameters:
    can:
      interface: socketcan                  # python-can interface: socketcan on the robot PC; virtual (one process) or udp_multicast (across processes) with emulated drives
      channel: can0                         # bring up with: sudo ip link set can0 up type can bitrate 1000000
      bitrate: 1000000                      # [bit/s] classical CAN; 500 Hz x 4 drives needs 1 Mbit/s (doc/performance.md)
      node_ids: [1, 2, 3, 4]                # CANopen node id of the drive of winch_1 .. winch_4
      master_node_id: 127                   # node id the driver's heartbeat is sent under (0x700 + id)
      mode: cst                             # cst (0x6071 torque from the PD voltage via the motor model) | csv (0x60FF) | csp (0x607A)
      drive_profile: ''                     # drive profile YAML (objects, PDO layout, optional EDS); '' = the shipped drive_profile.yaml
      max_bus_load: 0.5                     # refuse to start if the worst-case computed bus load is above this fraction
      boot_timeout: 5.0                     # [s] wait for every drive's boot-up message after the NMT reset
      sdo_timeout: 0.3                      # [s] per SDO request (boot, re-configuration, mode read before enable)
      sdo_retries: 2                        # an SDO request that timed out is sent again this often before the drive counts as failed
      command_timeout: 0.1                  # [s] watchdog: the supervisor stops the carrier if no valid command answers the published states for this long (50 cycles at 500 Hz; as sim_plant)
      lockstep_timeout: 5.0                 # [s] of wall time, lockstep only (emulated drives: ccpr_drive_emulator --lockstep, sim_can --lockstep): no answer from a peer (the controller to a state, the drives to a SYNC, the driver's next SYNC) for this long means it died; the simulated clock waits for it until then, so a slow host only slows the run down
      realtime_priority: 50                 # SCHED_FIFO priority of the driver's threads (0 = normal; needs CAP_SYS_NICE or an rtprio limit)
      tf_rate_hz: 50.0                      # [Hz] world -> carrier (forward kinematics) on /tf (0 = every cycle); carrier -> camera_mount once on /tf_static
      max_lost_tpdo: 3                      # consecutive SYNC cycles without a TPDO from a drive before it counts as lost
      csv_position_gain: 20.0               # [1/s] csv: target velocity = winch_setpoint velocity + gain * position error
      max_setpoint_jump: 0.2                # [rad] csp/csv: refuse to enable if winch_setpoint is farther than this from the winch (below it, the set-points ramp in from the winch)
      heartbeat:
        master_period: 0.05                 # [s] heartbeat the driver produces; every drive consumes it (0x1016)
        drive_consumer_timeout: 0.2         # [s] a drive stops itself if the driver's heartbeat is absent this long
        drive_period: 0.05                  # [s] heartbeat each drive produces (0x1017)
        drive_timeout: 0.15                 # [s] the driver quick-stops all drives if a drive's heartbeat is absent this long
      failsafe:
        # What a drive does by itself when this computer or the bus dies (its heartbeat consumer
        # 0x1016 times out). Written at boot and read back. A drive that lacks 0x1016 or 0x6007
        # is refused at enable: it would keep its last torque with nobody watching.
        abort_connection_option: 3          # 0x6007: 3 = quick stop (then hold), 2 = disable voltage (brakes), 1 = fault; 0 (no action) is refused
        communication_error: 0              # 0x1029:1 where the drive has it: 0 = NMT pre-operational (stop using PDOs), 1 = no change, 2 = NMT stopped
        external_watchdog: false            # true ONLY if the rig has another watchdog that stops the drives when this PC dies (safety relay on STO, ...)
      units:
        # assumed until the real drive's parameters are read (see doc/hardware.md, "Check on the real drive before the first run"):
        counts_per_rev: 16384               # encoder counts per motor revolution (after quadrature); 0x6064 unit
        velocity_units_per_rps: 16384.0     # device velocity units (0x60FF, 0x606C) per motor rev/s; = counts/s here
        rated_torque: 0.5                   # [N m] motor rated torque (0x6076); 0x6071/0x6077 are per mille of it
        polarity: [1, 1, 1, 1]              # +1 if the drive's positive direction pays rope out, -1 if it winds it in
      homing:
        position: [1.8, 0.3, -0.3]          # [m] known carrier position at ~/set_home (the paper's start point)
        file: ''                            # offsets file; '' = $ROS_HOME/ccpr_ros/winch_home.yaml (~/.ros/...)
        tolerance: 0.05                     # [m] ~/set_home refuses if the saved home puts the carrier farther than this from position (delete the file to home anyway)
        encoder: incremental                # incremental: a drive that power-cycles loses its position (home again); absolute: it keeps it
